"""Differentiable rasterizer of 3D Gaussians: one function, three interchangeable backends.

``rasterize`` alpha-composites projected 3D Gaussians front to back (features, depth and
silhouette in one pass) with gsplat's conventions. Backends: ``"cpu"`` (compiled C++/OpenMP
kernel with an analytic backward), ``"reference"`` (pure PyTorch, dense, slow; the
specification the others are tested against) and ``"gsplat"`` (CUDA, optional). This package
renders; it does not own Gaussians, losses or optimisers.

Image formation (shared by all backends; constants in :mod:`.constants`):

* EWA projection: ``cov2d = J W cov3d W^T J^T + 0.3 I`` with the pinhole Jacobian ``J`` at the
  camera-space centre (its ray clamped to 1.3x the field of view, as gsplat), centre
  ``u = fx x / z + cx``; pixel ``(u, v)`` is sampled at ``(u + 0.5, v + 0.5)``.
* Culled (radius 0, no contribution, zero gradient): camera z outside ``[near, far]``, a
  singular 2D covariance, opacity below 1/255, a screen box that misses the image, or a
  non-finite parameter.
* Per pixel, Gaussians in increasing camera z of their centres (ties by index):
  ``alpha_i = min(0.99, o_i exp(-0.5 d^T conic d))``; pairs with ``alpha_i < 1/255`` are skipped;
  the pixel stops before the pair that would make ``T <= 1e-4``; black background.
* Outputs: ``features = sum_i w_i f_i``, ``depth = sum_i w_i z_i`` (not normalised, gsplat "D",
  SplaTAM's depth), ``alpha = sum_i w_i``, with ``w_i = alpha_i T_i``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.splat.rasterizer import cpu, reference  # cpu: registers the kernel, builds lazily
from octosplat.splat.rasterizer.inputs import RasterInputs, count_invalid, validate_inputs

log = logging.getLogger(__name__)

__all__ = ["RasterOutput", "available_backends", "rasterize"]

_WARNED: set[str] = set()


@dataclass
class RasterOutput:
    """What :func:`rasterize` returns.

    Attributes:
        features: [H, W, D] ``sum_i w_i f_i`` (``w_i = alpha_i T_i``, front to back).
        depth: [H, W] ``sum_i w_i z_i``, metres; not normalised by alpha (gsplat "D").
        alpha: [H, W] ``sum_i w_i``, the silhouette, in [0, 1).
        meta: ``"backend"`` (str, the one that ran), ``"radii"`` ([N] int32 screen radius in px,
            0 = culled), ``"num_visible"`` (int), ``"num_invalid"`` (int, Gaussians culled for a
            non-finite parameter), ``"means2d"`` ([N, 2] projected centres, px, part of the
            autograd graph: call ``retain_grad()`` on it before ``backward`` to read screen-space
            gradients for densification), ``"depths"`` ([N] camera z of the centres, metres).
    """

    features: Tensor
    depth: Tensor
    alpha: Tensor
    meta: dict[str, Any] = field(default_factory=dict)


def _warn_once(key: str, message: str, *args: object) -> None:
    if key not in _WARNED:
        _WARNED.add(key)
        log.warning(message, *args)


def _cpu_kernel_ready() -> bool:
    return cpu.kernel_available()


def _gsplat_ready() -> bool:
    from octosplat.splat.rasterizer import gsplat_backend

    return gsplat_backend.gsplat_ready()


def available_backends() -> list[str]:
    """Backends that can run here, fastest first (``"reference"`` is always last).

    The first call may compile the CPU kernel (about a minute; cached afterwards).
    """
    names = []
    if _gsplat_ready():
        names.append("gsplat")
    if _cpu_kernel_ready():
        names.append("cpu")
    names.append("reference")
    return names


def _resolve_backend(backend: str, inp: RasterInputs) -> str:
    on_cuda = inp.means.is_cuda
    if backend == "auto":
        if on_cuda:
            if _gsplat_ready():
                return "gsplat"
            _warn_once(
                "no-gsplat", "gsplat is not importable; rendering CUDA tensors with the slow reference"
            )
            return "reference"
        if _cpu_kernel_ready():
            return "cpu"
        _warn_once("no-cpu", "the CPU rasterizer kernel is unavailable; using the slow reference rasterizer")
        return "reference"
    if backend == "cpu":
        if on_cuda:
            raise ValidationError("backend", backend, "'gsplat', 'reference' or 'auto' for CUDA tensors")
        if not _cpu_kernel_ready():
            raise RuntimeError("backend 'cpu' requested but the CPU rasterizer kernel could not be built")
    if backend == "gsplat":
        if not on_cuda:
            raise ValidationError("backend", backend, "'cpu', 'reference' or 'auto' for CPU tensors")
        if not _gsplat_ready():
            raise RuntimeError("backend 'gsplat' requested but gsplat is not importable")
    return backend


def _rasterize_reference(inp: RasterInputs) -> RasterOutput:
    proj = reference.project(inp)
    features, depth, alpha = reference.composite(proj, inp.opacities, inp.features, inp.width, inp.height)
    meta = {
        "radii": proj.radii.amax(dim=-1) if proj.radii.numel() else proj.radii.new_zeros(0),
        "num_visible": int(proj.visible.sum()),
        "num_invalid": count_invalid(proj.invalid, inp),
        "means2d": proj.means2d,
        "depths": proj.depths,
    }
    return RasterOutput(features, depth, alpha, meta)


def rasterize(
    means: Tensor,
    scales: Tensor,
    quats: Tensor | None,
    opacities: Tensor,
    features: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    near: float = 0.01,
    far: float = 100.0,
    backend: str = "auto",
) -> RasterOutput:
    """Render features, depth and silhouette of 3D Gaussians for one pinhole camera.

    Differentiable with respect to ``means``, ``scales``, ``quats``, ``opacities`` and
    ``features`` (not ``viewmat`` or ``K``).

    Args:
        means: [N, 3] centres in world coordinates, metres.
        scales: [N, 3] standard deviations along the Gaussian's axes, metres; isotropic callers
            pass [N, 1], one for the three axes (cheaper than an expanded [N, 3]: no copy and
            no sum of the three axes' gradients outside the kernel).
        quats: [N, 4] rotations as wxyz quaternions (need not be normalised), or None for
            axis-aligned Gaussians (identity rotation; the natural choice for isotropic ones).
        opacities: [N] (or [N, 1]) opacities in (0, 1), after the sigmoid.
        features: [N, D] channels to composite (RGB, semantics, ...; D >= 0).
        viewmat: [4, 4] world-to-camera transform, OpenCV camera axes (x right, y down, z forward).
        K: [3, 3] pixel intrinsics (fx, fy, cx, cy used; u = fx x / z + cx, centres at +0.5).
        width: image width W, px.
        height: image height H, px.
        near: Gaussians whose centre has camera z below this are culled, metres (> 0).
        far: Gaussians whose centre has camera z above this are culled, metres.
        backend: "auto" (gsplat for CUDA tensors when importable, else the compiled CPU kernel,
            else the reference with one logged warning), "cpu", "reference" or "gsplat".

    Returns:
        :class:`RasterOutput` with [H, W, D] features, [H, W] depth and [H, W] alpha, in the
        dtype of ``means`` (the CPU kernel computes in float32).

    Raises:
        ValidationError: for a malformed argument (shape, dtype, device, camera, size, backend).
        RuntimeError: when a backend named explicitly cannot run here.
    """
    inp = validate_inputs(
        means, scales, quats, opacities, features, viewmat, K, width, height, near, far, backend
    )
    chosen = _resolve_backend(backend, inp)
    if chosen == "cpu":
        out = cpu.rasterize_cpu(inp)
    elif chosen == "gsplat":
        from octosplat.splat.rasterizer import gsplat_backend

        out = gsplat_backend.rasterize_gsplat(inp)
    else:
        out = _rasterize_reference(inp)
    out.meta["backend"] = chosen
    return out
