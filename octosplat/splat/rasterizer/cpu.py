"""CPU backend: the compiled C++/OpenMP kernel (csrc/) wrapped in autograd Functions.

Two Functions, like gsplat: the EWA projection (means, scales, quats -> means2d, conics, depths)
and the compositing (screen-space Gaussians -> features, depth, alpha), each with an analytic
backward in C++. Computes in float32; builds on first use through ``octosplat.core.native``.
"""

from __future__ import annotations

import functools
import hashlib
import logging
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from octosplat.core import native
from octosplat.splat.rasterizer import constants as C
from octosplat.splat.rasterizer.inputs import RasterInputs, count_invalid

if TYPE_CHECKING:
    from octosplat.splat.rasterizer import RasterOutput

log = logging.getLogger(__name__)

CSRC = Path(__file__).parent / "csrc"
SOURCES = [CSRC / "projection.cpp", CSRC / "composite.cpp", CSRC / "bindings.cpp"]

#: Rows per band of the compositing kernel (a band is the unit of parallel work); None picks
#: one from the image height. Neither the image nor the gradients depend on the thread count.
BAND_HEIGHT: int | None = None


def band_height(height: int) -> int:
    """Rows per band: about sixteen bands per image, 8 to 32 rows (taller bands cost less per
    Gaussian, more bands balance better)."""
    if BAND_HEIGHT is not None:
        return BAND_HEIGHT
    return max(8, min(32, height // 16))


#: Skip the geometry of Gaussians whose screen box certainly misses the image (a bound from the
#: centre and the largest scale, checked before the exact test). The image, the radii, the depths
#: and every gradient are the same either way; only the projected centre and conic of a culled
#: Gaussian, which nothing reads, are then left at zero.
PRE_CULL: bool = True

#: The constants in the order the kernel expects them.
KERNEL_CONSTANTS: list[float] = [
    C.EPS2D,
    C.ALPHA_THRESHOLD,
    C.MAX_ALPHA,
    C.TRANSMITTANCE_MIN,
    C.EXTENT_CAP,
    C.JACOBIAN_FOV_MARGIN,
]


@functools.lru_cache(maxsize=1)
def _extension_name() -> str:
    # The shared header is not among the compiled sources, so its text goes into the name.
    digest = hashlib.sha256()
    for path in sorted(CSRC.iterdir()):
        if path.suffix in (".h", ".cpp"):
            digest.update(path.read_bytes())
    return "octosplat_raster_" + digest.hexdigest()[:10]


def kernel() -> Any:
    """The compiled extension module (built on first call, then cached).

    Raises:
        RuntimeError: when the build fails (the message holds the compiler's last lines).
    """
    return native.load_extension(_extension_name(), SOURCES)


native.register_kernel("rasterizer", kernel)  # built ahead of time by `octosplat doctor --build`


def kernel_ready(load: Callable[[], object], what: str, logger: logging.Logger = log) -> bool:
    """True when ``load()`` returns a compiled kernel; a RuntimeError (a failed build) is logged
    at debug level as "<what> unavailable: ..." on ``logger`` and answers False.

    ``octosplat.core.native`` remembers a failed build, so asking again is cheap.
    """
    try:
        load()
    except RuntimeError as e:
        logger.debug("%s unavailable: %s", what, e)
        return False
    return True


def kernel_available() -> bool:
    """True when the kernel is built or builds now; a failure is logged once and remembered."""
    return kernel_ready(kernel, "CPU rasterizer kernel")


def as_f32(t: Tensor) -> Tensor:
    """``t`` as a contiguous float32 tensor (what the compiled kernels take)."""
    return t.to(torch.float32).contiguous()


def grad_or_zeros(g: Tensor | None, like: Tensor) -> Tensor:
    """An incoming gradient for a kernel's backward: ``g`` in float32, or zeros like ``like``
    where autograd passes None (the output took no part in the loss)."""
    return torch.zeros_like(like) if g is None else as_f32(g)


class _Project(torch.autograd.Function):
    """EWA projection: (means, scales, quats) -> (means2d, conics, depths, radii, invalid)."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: FunctionCtx,
        means: Tensor,
        scales: Tensor,
        quats: Tensor | None,
        opacities: Tensor,
        viewmat: Tensor,
        K: Tensor,
        width: int,
        height: int,
        near: float,
        far: float,
    ) -> tuple[Tensor, ...]:
        q = quats if quats is not None else means.new_empty(0)
        means2d, conics, depths, radii, invalid = kernel().project_forward(
            means, scales, q, opacities, viewmat, K, width, height, near, far, KERNEL_CONSTANTS, PRE_CULL
        )
        ctx.save_for_backward(means, scales, q, viewmat, K, radii, conics)
        ctx.has_quats = quats is not None
        ctx.size = (width, height)
        ctx.mark_non_differentiable(radii, invalid)
        return means2d, conics, depths, radii, invalid

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, v_means2d: Tensor, v_conics: Tensor, v_depths: Tensor, *_: Any) -> tuple:
        means, scales, q, viewmat, K, radii, conics = ctx.saved_tensors
        v_means, v_scales, v_quats = kernel().project_backward(
            means,
            scales,
            q,
            viewmat,
            K,
            ctx.size[0],
            ctx.size[1],
            radii,
            conics,
            grad_or_zeros(v_means2d, conics[:, :2]),
            grad_or_zeros(v_conics, conics),
            grad_or_zeros(v_depths, conics[:, 0]),
            KERNEL_CONSTANTS,
        )
        return (
            v_means,
            v_scales,
            (v_quats if ctx.has_quats else None),
            None,
            None,
            None,
            None,
            None,
            None,
            None,
        )


class _Composite(torch.autograd.Function):
    """Front-to-back compositing: screen-space Gaussians -> (features, depth, alpha) images."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: FunctionCtx,
        means2d: Tensor,
        conics: Tensor,
        depths: Tensor,
        opacities: Tensor,
        features: Tensor,
        radii: Tensor,
        width: int,
        height: int,
    ) -> tuple[Tensor, Tensor, Tensor]:
        bh = band_height(height)
        outs = kernel().composite_forward(
            means2d, conics, depths, opacities, features, radii, width, height, bh, KERNEL_CONSTANTS
        )
        feats, depth, alpha, final_T, last_rank, *bins = outs  # bins: order, bands, slots, packed splats
        ctx.save_for_backward(*bins, feats, depth, final_T, last_rank)
        ctx.size = (means2d.shape[0], width, height, bh)
        return feats, depth, alpha

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, v_feats: Tensor, v_depth: Tensor, v_alpha: Tensor) -> tuple:
        saved = ctx.saved_tensors
        feats, depth = saved[6], saved[7]
        grads = kernel().composite_backward(
            *saved,
            grad_or_zeros(v_feats, feats),
            grad_or_zeros(v_depth, depth),
            grad_or_zeros(v_alpha, depth),
            *ctx.size,
            KERNEL_CONSTANTS,
        )
        return (*grads, None, None, None)


def rasterize_cpu(inp: RasterInputs) -> RasterOutput:
    """Render ``inp`` (CPU tensors) with the compiled kernel; returns a RasterOutput."""
    from octosplat.splat.rasterizer import RasterOutput

    dtype = inp.means.dtype
    means, scales, opacities = as_f32(inp.means), as_f32(inp.scales), as_f32(inp.opacities)
    quats = as_f32(inp.quats) if inp.quats is not None else None
    viewmat, K = as_f32(inp.viewmat), as_f32(inp.K)
    means2d, conics, depths, radii, invalid = _Project.apply(
        means, scales, quats, opacities, viewmat, K, inp.width, inp.height, inp.near, inp.far
    )
    feats, depth, alpha = _Composite.apply(
        means2d, conics, depths, opacities, as_f32(inp.features), radii, inp.width, inp.height
    )
    r = torch.maximum(radii[:, 0], radii[:, 1])  # per-axis radii >= 0; faster than amax over 2
    meta = {
        "radii": r,
        "num_visible": int(torch.count_nonzero(r)),
        "num_invalid": count_invalid(invalid, inp),
        "means2d": means2d,
        "depths": depths,
    }
    return RasterOutput(feats.to(dtype), depth.to(dtype), alpha.to(dtype), meta)
