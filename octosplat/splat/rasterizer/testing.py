"""Synthetic Gaussian scenes for the rasterizer's tests and benchmark (deterministic, seeded).

``random_scene`` scatters Gaussians around and outside a camera frustum; ``plant_row_scene``
puts ~1 px Gaussians on a plant-row-like surface 0.4-1.0 m away (the mapping workload). The
camera and sampling helpers (``pinhole_K``, ``viewmat_looking_at``, ``frustum_points``, ...) serve
the scene generators of plugin rasterizers too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from octosplat.core.geometry import invert, look_at


def pinhole_K(width: int, height: int, focal: float | None = None) -> torch.Tensor:
    """[3, 3] intrinsics with focal ``focal`` px (default 525 * W / 640) and a centred principal point."""
    f = 525.0 * width / 640.0 if focal is None else focal
    return torch.tensor([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def viewmat_looking_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> torch.Tensor:
    """[4, 4] float64 world-to-camera transform (OpenCV axes) of a camera at ``eye`` facing ``target``."""
    return torch.from_numpy(invert(look_at(np.array(eye), np.array(target))))


def camera_to_world(p_cam: torch.Tensor, viewmat: torch.Tensor) -> torch.Tensor:
    """[N, 3] camera-frame points -> world frame, for the world-to-camera ``viewmat``."""
    T_world_cam = torch.linalg.inv(viewmat)
    return p_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def uniform(g: torch.Generator, lo: float, hi: float, *shape: int) -> torch.Tensor:
    """float64 samples of ``shape``, uniform in [lo, hi), drawn from ``g``."""
    return lo + (hi - lo) * torch.rand(*shape, generator=g, dtype=torch.float64)


def frustum_points(
    g: torch.Generator,
    n: int,
    K: torch.Tensor,
    width: int,
    height: int,
    depth_range: tuple[float, float],
    spread: float,
) -> torch.Tensor:
    """[N, 3] float64 camera-frame points, metres: camera z uniform in ``depth_range``, then the
    pixel (u, v) uniform over the image widened ``spread`` times about its centre (``spread`` > 1
    puts some outside the view); back-projected through ``K``. Draws z, u, v from ``g`` in turn."""
    z = uniform(g, *depth_range, n)
    u = uniform(g, -(spread - 1) / 2 * width, (spread + 1) / 2 * width, n)
    v = uniform(g, -(spread - 1) / 2 * height, (spread + 1) / 2 * height, n)
    return torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], dim=-1)


def cast_scene(scene: dict[str, Any], dtype: torch.dtype) -> dict[str, Any]:
    """``scene`` with every tensor converted to ``dtype`` (other values as they are)."""
    return {k: (v.to(dtype) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}


def render_with_grads(
    render: Callable[..., Any],
    scene: dict[str, Any],
    params: tuple[str, ...],
    images: tuple[str, ...],
    backend: str,
    seed: int = 0,
    **kw: Any,
) -> tuple[Any, dict[str, torch.Tensor]]:
    """Render ``scene`` and backpropagate a random weighted sum of its images.

    Args:
        render: the rasterizer, called as ``render(**scene, backend=backend, **kw)``.
        scene: its keyword arguments (as ``random_scene`` returns them).
        params: names of the tensors to differentiate; each one present and not None is cloned
            into a new leaf that requires grad.
        images: names of the output's images in the loss, in order; image ``img`` adds
            ``(img * w).sum()``, ``w`` uniform in [0, 1) drawn in float64 from ``seed``.
        backend: passed to ``render``.
        seed: seed of the weights.
        **kw: further arguments of ``render``.

    Returns:
        (the output, {name: gradient} for every differentiated tensor).
    """
    leaves = {k: scene[k].clone().requires_grad_(True) for k in params if scene.get(k) is not None}
    out = render(**{**scene, **leaves}, backend=backend, **kw)
    g = torch.Generator().manual_seed(seed)
    loss = sum(
        (img * torch.rand(img.shape, generator=g, dtype=torch.float64).to(img.dtype)).sum()
        for img in (getattr(out, name) for name in images)
    )
    loss.backward()
    return out, {k: p.grad for k, p in leaves.items()}


def random_scene(
    n: int,
    d: int,
    width: int,
    height: int,
    *,
    anisotropic: bool = True,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    depth_range: tuple[float, float] = (0.5, 2.0),
    spread: float = 1.3,
    scale_range: tuple[float, float] = (0.01, 0.06),
    opacity_range: tuple[float, float] = (0.05, 0.95),
) -> dict[str, Any]:
    """Gaussians at random depths inside and (with ``spread`` > 1) partly outside the frustum.

    Returns:
        keyword arguments for ``rasterize``: means [N, 3], scales [N, 3], quats [N, 4] or None,
        opacities [N], features [N, D], viewmat [4, 4], K [3, 3], width, height.
    """
    g = torch.Generator().manual_seed(seed)
    K = pinhole_K(width, height, focal=0.9 * width)
    viewmat = viewmat_looking_at((0.3, -1.5, 0.8), (0.0, 0.0, 0.6))
    p_cam = frustum_points(g, n, K, width, height, depth_range, spread)
    log_lo, log_hi = math.log(scale_range[0]), math.log(scale_range[1])
    if anisotropic:
        scales = torch.exp(uniform(g, log_lo, log_hi, n, 3))
        quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    else:
        scales = torch.exp(uniform(g, log_lo, log_hi, n, 1)).expand(n, 3).clone()
        quats = None
    scene = {
        "means": camera_to_world(p_cam, viewmat),
        "scales": scales,
        "quats": quats,
        "opacities": uniform(g, *opacity_range, n),
        "features": torch.rand(n, d, generator=g, dtype=torch.float64),
        "viewmat": viewmat,
        "K": K,
        "width": width,
        "height": height,
    }
    return cast_scene(scene, dtype)


def plant_row_scene(
    n: int, width: int, height: int, *, d: int = 6, seed: int = 0, dtype: torch.dtype = torch.float32
) -> dict[str, Any]:
    """Isotropic Gaussians on a plant-row-like height field seen by a 525 * W / 640 px camera.

    Ground at 0.55-1.0 m from the camera, plant bumps up to 0.15 m closer, 1 cm depth jitter;
    every centre projects into the image. Radius = depth / f (about 1 px), opacity 0.5, features
    uniform in [0, 1). Returns ``rasterize`` keyword arguments (quats None, scales [N, 3]).
    """
    g = torch.Generator().manual_seed(seed)
    K = pinhole_K(width, height)
    f = float(K[0, 0])
    u = torch.rand(n, generator=g, dtype=torch.float64) * width
    v = torch.rand(n, generator=g, dtype=torch.float64) * height
    un, vn = u / width, v / height
    ground = 0.55 + 0.45 * vn
    bumps = 0.15 * torch.clamp(torch.sin(2 * math.pi * 3 * un) * torch.cos(2 * math.pi * 2 * vn), min=0)
    z = ground - bumps + 0.01 * torch.randn(n, generator=g, dtype=torch.float64)
    p_cam = torch.stack([(u - K[0, 2]) / f * z, (v - K[1, 2]) / f * z, z], dim=-1)
    viewmat = viewmat_looking_at((0.0, -0.7, 0.6), (0.0, 0.0, 0.2))
    scene = {
        "means": camera_to_world(p_cam, viewmat),
        "scales": (z / f)[:, None].expand(n, 3).clone(),
        "quats": None,
        "opacities": torch.full((n,), 0.5, dtype=torch.float64),
        "features": torch.rand(n, d, generator=g, dtype=torch.float64),
        "viewmat": viewmat,
        "K": K,
        "width": width,
        "height": height,
    }
    return cast_scene(scene, dtype)
