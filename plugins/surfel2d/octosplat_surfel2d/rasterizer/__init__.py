"""Differentiable rasterizer of 2D Gaussian surfels (2DGS, Huang et al. 2024) for one camera.

A surfel is an oriented disk: centre ``p``, rotation ``R`` (columns: tangents ``t_u``, ``t_v`` and
normal ``n``) and two tangent scales; local point (u, v) sits at ``p + s_u u t_u + s_v v t_v``.
Backends: ``"cpu"`` (compiled C++/OpenMP kernel, analytic backward, float32), ``"gsplat"`` (CUDA,
gsplat's ``rasterization_2dgs``, optional; its few differences are listed in
:mod:`.gsplat_backend`) and ``"reference"`` (pure PyTorch, dense, slow; the specification). This
package renders; it owns no parameters, losses (see :mod:`octosplat_surfel2d.losses`) or optimisers.

Image formation (constants in :mod:`.constants`):

* Ray-splat intersection: with the ray transform ``T = K' [s_u t_u, s_v t_v, p]`` (camera frame),
  pixel centre (x, y) defines the planes ``x T_w - T_u`` and ``y T_w - T_v`` in the surfel's
  homogeneous (u, v, 1) coordinates; their cross product is the hit. Pixel (i, j) has its centre
  at (i + 0.5, j + 0.5); ``u_px = fx x / z + cx``.
* Response ``G = exp(-rho / 2)`` with ``rho = min(u^2 + v^2, |x - c|^2 / sigma^2)``: the 2DGS
  low-pass filter, ``c`` the projected centre, ``sigma = sqrt(2) / 2`` px. Depth of the pair is the
  camera z of the hit, or of the centre where the filter answers.
* Per pixel, surfels in increasing camera z of their centres (ties by index), as 2DGS;
  ``alpha = min(0.99, o G)``; pairs with ``alpha < 1/255`` or a depth below ``near`` are skipped;
  the pixel stops before the pair that would make ``T <= 1e-4``; black background.
* Culled (no contribution, zero gradient): centre z outside ``[near, far]``, opacity below 1/255,
  a box that misses the image, a non-finite value or a zero quaternion.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.splat.rasterizer.gsplat_backend import gsplat_ready
from octosplat_surfel2d.rasterizer import cpu, gsplat_backend, reference
from octosplat_surfel2d.rasterizer.constants import DEFAULT_FAR, DEFAULT_NEAR
from octosplat_surfel2d.rasterizer.inputs import SurfelInputs, validate_inputs

log = logging.getLogger(__name__)

__all__ = ["SurfelOutput", "available_backends", "rasterize_surfels"]

_WARNED: set[str] = set()


@dataclass
class SurfelOutput:
    """What :func:`rasterize_surfels` returns (``w_i = alpha_i T_i``, front to back).

    Attributes:
        features: [H, W, D] ``sum_i w_i f_i``.
        depth: [H, W] ``sum_i w_i z_i``, metres, NOT normalised by alpha (the accumulated depth,
            as the core rasterizer); :meth:`expected_depth` divides by alpha.
        alpha: [H, W] ``sum_i w_i``, the silhouette, in [0, 1).
        normals: [H, W, 3] ``sum_i w_i n_i``, camera frame (OpenCV axes), each ``n_i`` a unit
            normal facing the camera; not normalised.
        distortion: [H, W] depth distortion ``sum_{i<j} w_i w_j (z_i - z_j)^2``, m^2: the squared
            form 2DGS's rasterizer computes, on metric camera depth instead of its NDC depth.
        meta: ``"backend"`` (str), ``"num_visible"`` (int), ``"num_invalid"`` (int),
            ``"boxes"`` ([N, 4] int32 pixel boxes x0, x1, y0, y1, empty where culled),
            ``"means2d"`` ([N, 2] projected centres, px, in the autograd graph: ``retain_grad()``
            it for densification), ``"depths"`` ([N] camera z of the centres, metres).
    """

    features: Tensor
    depth: Tensor
    alpha: Tensor
    normals: Tensor
    distortion: Tensor
    meta: dict[str, Any] = field(default_factory=dict)

    def expected_depth(self, min_alpha: float = 1e-6) -> Tensor:
        """[H, W] ``depth / alpha`` (2DGS's expected depth), 0 where alpha < ``min_alpha``."""
        covered = self.alpha >= min_alpha
        return torch.where(
            covered, self.depth / torch.clamp(self.alpha, min=min_alpha), torch.zeros_like(self.depth)
        )


def _gsplat_ready() -> bool:
    return gsplat_ready(gsplat_backend.ENTRY)


def available_backends() -> list[str]:
    """Backends that can run here, fastest first (the first call may compile the kernel)."""
    gpu = ["gsplat"] if _gsplat_ready() else []
    return gpu + (["cpu"] if cpu.kernel_available() else []) + ["reference"]


def _fallback(reason: str) -> str:
    if reason not in _WARNED:
        _WARNED.add(reason)
        log.warning("%s; using the slow reference surfel rasterizer", reason)
    return "reference"


def _resolve_backend(backend: str, inp: SurfelInputs) -> str:
    on_cuda = inp.means.is_cuda
    if backend == "auto":
        if on_cuda:
            return "gsplat" if _gsplat_ready() else _fallback("gsplat is not importable for CUDA tensors")
        if inp.means.device.type == "cpu" and cpu.kernel_available():
            return "cpu"
        return _fallback("the CPU surfel kernel is unavailable here")
    if backend == "cpu":
        if inp.means.device.type != "cpu":
            raise ValidationError(
                "backend", backend, "'gsplat', 'reference' or 'auto' for tensors not on the CPU"
            )
        if not cpu.kernel_available():
            raise RuntimeError("backend 'cpu' requested but the CPU surfel kernel could not be built")
    if backend == "gsplat":
        if not on_cuda:
            raise ValidationError("backend", backend, "'cpu', 'reference' or 'auto' for tensors not on CUDA")
        if not _gsplat_ready():
            raise RuntimeError("backend 'gsplat' requested but gsplat is not importable")
    return backend


def _rasterize_reference(inp: SurfelInputs, distortion: bool) -> SurfelOutput:
    proj = reference.project(inp)
    feats, depth, alpha, normals, dist = reference.composite(
        proj, inp.opacities, inp.features, inp.width, inp.height, inp.near, distortion
    )
    meta = {
        "num_visible": int(proj.visible.sum()),
        "boxes": proj.boxes,
        "means2d": proj.means2d,
        "depths": proj.depths,
    }
    return SurfelOutput(feats, depth, alpha, normals, dist, meta)


def rasterize_surfels(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    features: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    near: float = DEFAULT_NEAR,
    far: float = DEFAULT_FAR,
    backend: str = "auto",
    distortion: bool = True,
) -> SurfelOutput:
    """Render features, depth, silhouette, normals and depth distortion of 2D surfels.

    Differentiable with respect to ``means``, ``quats``, ``scales``, ``opacities`` and
    ``features`` (not ``viewmat`` or ``K``).

    Args:
        means: [N, 3] surfel centres, world frame, metres.
        quats: [N, 4] wxyz rotations (need not be normalised); rotation columns are the tangents
            t_u, t_v and the normal.
        scales: [N, 2] standard deviations along t_u and t_v, metres (after the exp activation).
        opacities: [N] (or [N, 1]) opacities in (0, 1), after the sigmoid.
        features: [N, D] channels to composite (RGB, semantics, ...; D >= 0).
        viewmat: [4, 4] world-to-camera transform, OpenCV camera axes (x right, y down, z forward).
        K: [3, 3] pixel intrinsics (fx, fy, cx, cy used).
        width: image width W, px.
        height: image height H, px.
        near: near plane, metres: centres and ray hits nearer than this are dropped (2DGS uses a
            fixed 0.2 m; the default suits close manipulator views).
        far: centres farther than this (camera z) are culled, metres.
        backend: "auto" (gsplat for CUDA tensors when importable, the CPU kernel for CPU tensors,
            else the reference with one logged warning), "cpu", "gsplat" or "reference".
        distortion: compute the depth distortion map (the reference's pairwise sum is
            quadratic in the surfels per pixel; the kernel's and gsplat's cost one extra channel).

    Returns:
        :class:`SurfelOutput` in the dtype of ``means`` (the CPU kernel computes in float32).

    Raises:
        ValidationError: for a malformed argument (shape, dtype, device, camera, size, backend).
        RuntimeError: when ``backend="cpu"`` or ``"gsplat"`` cannot run here.
    """
    inp = validate_inputs(
        means, quats, scales, opacities, features, viewmat, K, width, height, near, far, backend
    )
    chosen = _resolve_backend(backend, inp)
    if chosen == "cpu":
        out = cpu.rasterize_cpu(inp)
    elif chosen == "gsplat":
        out = gsplat_backend.rasterize_gsplat(inp, distortion)
    else:
        out = _rasterize_reference(inp, distortion)
    if not distortion:
        out.distortion = torch.zeros_like(out.depth)
    out.meta["backend"] = chosen
    out.meta["num_invalid"] = inp.num_invalid
    return out
