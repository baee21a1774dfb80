"""CPU backend: the compiled C++/OpenMP surfel kernel (``surfel_kernel.cpp``) in autograd Functions.

Two Functions: the projection (means, quats, scales -> ray transforms, centres, normals) and the
compositing (screen-space surfels -> images), each with an analytic backward in C++. Computes
in float32; built on first use through ``octosplat.core.native`` (cached afterwards).
"""

from __future__ import annotations

import functools
import hashlib
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from octosplat.core import native
from octosplat.splat.rasterizer.cpu import as_f32, band_height, grad_or_zeros, kernel_ready
from octosplat_surfel2d.rasterizer import constants as C
from octosplat_surfel2d.rasterizer.inputs import SurfelInputs

if TYPE_CHECKING:
    from octosplat_surfel2d.rasterizer import SurfelOutput

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("surfel_kernel.cpp")

#: Name under which ``octosplat doctor --build`` lists the kernel once this module is imported.
KERNEL_NAME = "surfel2d_rasterizer"

#: The constants in the order the kernel expects them.
KERNEL_CONSTANTS: list[float] = [
    C.ALPHA_THRESHOLD,
    C.MAX_ALPHA,
    C.TRANSMITTANCE_MIN,
    C.FILTER_INV_SQUARE,
    C.BOX_PAD,
]


@functools.lru_cache(maxsize=1)
def _extension_name() -> str:
    return "octosplat_surfel2d_" + hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:10]


def kernel() -> Any:
    """The compiled extension module (built on the first call, then cached).

    Raises:
        RuntimeError: when the build fails (the message holds the compiler's last lines).
    """
    return native.load_extension(_extension_name(), [SOURCE])


native.register_kernel(KERNEL_NAME, kernel)


def kernel_available() -> bool:
    """True when the kernel is built or builds now; a failure is logged once and remembered."""
    return kernel_ready(kernel, "CPU surfel kernel", log)


class _Project(torch.autograd.Function):
    """(means, quats, scales) -> (transmats [N, 9], means2d, normals, depths, boxes).

    The kernel's transmats map to pixel coordinates relative to the principal point
    (``diag(fx, fy, 1) [s_u t_u, s_v t_v, p]``), the reference's ``K' [...]`` less its cx, cy terms.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: FunctionCtx,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        viewmat: Tensor,
        K: Tensor,
        width: int,
        height: int,
        near: float,
        far: float,
    ) -> tuple[Tensor, ...]:
        transmats, means2d, normals, depths, boxes = kernel().project_forward(
            means, quats, scales, opacities, viewmat, K, width, height, near, far, KERNEL_CONSTANTS
        )
        ctx.save_for_backward(means, quats, scales, viewmat, K, boxes)
        ctx.mark_non_differentiable(depths, boxes)
        return transmats, means2d, normals, depths, boxes

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, v_T: Tensor, v_m2: Tensor, v_n: Tensor, *_: Any) -> tuple:
        means, quats, scales, viewmat, K, boxes = ctx.saved_tensors
        n = means.shape[0]
        zeros = means.new_zeros
        v_means, v_quats, v_scales = kernel().project_backward(
            means,
            quats,
            scales,
            viewmat,
            K,
            boxes,
            grad_or_zeros(v_T, zeros(n, 9)),
            grad_or_zeros(v_m2, zeros(n, 2)),
            grad_or_zeros(v_n, zeros(n, 3)),
        )
        return v_means, v_quats, v_scales, None, None, None, None, None, None, None


class _Composite(torch.autograd.Function):
    """Screen-space surfels -> (features, normals, depth, depth^2, alpha) images."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: FunctionCtx,
        transmats: Tensor,
        means2d: Tensor,
        normals: Tensor,
        depths: Tensor,
        opacities: Tensor,
        features: Tensor,
        boxes: Tensor,
        width: int,
        height: int,
        principal_point: tuple[float, float],
        near: float,
    ) -> tuple[Tensor, ...]:
        bh = band_height(height)
        cx, cy = principal_point
        outs = kernel().composite_forward(
            transmats, means2d, normals, depths, opacities, features, boxes, width, height, bh, cx, cy, near,
            KERNEL_CONSTANTS,
        )  # fmt: skip
        feats, norm_img, depth, depth2, alpha, final_T, last_rank, *bins = outs
        ctx.save_for_backward(*bins, feats, norm_img, depth, depth2, final_T, last_rank)
        ctx.size = (means2d.shape[0], width, height, bh, cx, cy, near)
        return feats, norm_img, depth, depth2, alpha

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, v_f: Tensor, v_n: Tensor, v_d: Tensor, v_d2: Tensor, v_a: Tensor) -> tuple:
        saved = ctx.saved_tensors
        feats, norm_img, depth = saved[6], saved[7], saved[8]
        grads = kernel().composite_backward(
            *saved,
            grad_or_zeros(v_f, feats),
            grad_or_zeros(v_n, norm_img),
            grad_or_zeros(v_d, depth),
            grad_or_zeros(v_d2, depth),
            grad_or_zeros(v_a, depth),
            *ctx.size,
            KERNEL_CONSTANTS,
        )
        v_T, v_m2, v_norm, v_o, v_feat = grads
        return v_T, v_m2, v_norm, None, v_o, v_feat, None, None, None, None, None


def rasterize_cpu(inp: SurfelInputs) -> SurfelOutput:
    """Render ``inp`` (CPU tensors) with the compiled kernel; returns a SurfelOutput.

    The distortion is ``alpha * sum w z^2 - (sum w z)^2``, which equals the pairwise sum
    ``sum_{i<j} w_i w_j (z_i - z_j)^2`` (clamped at 0 against float32 rounding).
    """
    from octosplat_surfel2d.rasterizer import SurfelOutput

    dtype = inp.means.dtype
    means, quats, scales, opac = (as_f32(t) for t in (inp.means, inp.quats, inp.scales, inp.opacities))
    viewmat, K = as_f32(inp.viewmat), as_f32(inp.K)
    T, means2d, normals, depths, boxes = _Project.apply(
        means, quats, scales, opac, viewmat, K, inp.width, inp.height, inp.near, inp.far
    )
    feats, norm_img, depth, depth2, alpha = _Composite.apply(
        T, means2d, normals, depths, opac, as_f32(inp.features), boxes, inp.width, inp.height,
        (float(inp.K[0, 2]), float(inp.K[1, 2])), inp.near,
    )  # fmt: skip
    distortion = torch.clamp(alpha * depth2 - depth * depth, min=0.0)
    meta = {
        "num_visible": int((boxes[:, 0] <= boxes[:, 1]).sum()),
        "boxes": boxes,
        "means2d": means2d,
        "depths": depths,
    }
    out = (feats, depth, alpha, norm_img, distortion)
    return SurfelOutput(*(t.to(dtype) for t in out), meta=meta)
