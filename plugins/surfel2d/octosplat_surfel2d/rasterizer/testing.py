"""Synthetic surfel scenes for the surfel rasterizer's tests and benchmark (deterministic, seeded)."""

from __future__ import annotations

import math
from typing import Any

import torch

from octosplat.splat.rasterizer.testing import (
    camera_to_world,
    cast_scene,
    frustum_points,
    pinhole_K,
    uniform,
    viewmat_looking_at,
)


def random_surfels(
    n: int,
    d: int,
    width: int,
    height: int,
    *,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    depth_range: tuple[float, float] = (0.3, 1.5),
    spread: float = 1.3,
    scale_range: tuple[float, float] = (0.005, 0.04),
    opacity_range: tuple[float, float] = (0.05, 0.95),
) -> dict[str, Any]:
    """Randomly oriented surfels at random depths inside and (``spread`` > 1) partly outside the view.

    Returns:
        keyword arguments for ``rasterize_surfels``: means [N, 3], quats [N, 4], scales [N, 2],
        opacities [N], features [N, D], viewmat [4, 4], K [3, 3], width, height.
    """
    g = torch.Generator().manual_seed(seed)
    K = pinhole_K(width, height, focal=0.9 * width)
    viewmat = viewmat_looking_at((0.3, -1.2, 0.7), (0.0, 0.0, 0.4))
    p_cam = frustum_points(g, n, K, width, height, depth_range, spread)
    log_lo, log_hi = math.log(scale_range[0]), math.log(scale_range[1])
    scene = {
        "means": camera_to_world(p_cam, viewmat),
        "quats": torch.randn(n, 4, generator=g, dtype=torch.float64),
        "scales": torch.exp(uniform(g, log_lo, log_hi, n, 2)),
        "opacities": uniform(g, *opacity_range, n),
        "features": torch.rand(n, d, generator=g, dtype=torch.float64),
        "viewmat": viewmat,
        "K": K,
        "width": width,
        "height": height,
    }
    return cast_scene(scene, dtype)


def plant_row_surfels(
    n: int, width: int, height: int, *, d: int = 6, seed: int = 0, dtype: torch.dtype = torch.float32
) -> dict[str, Any]:
    """Surfels on the core benchmark's plant-row surface (``plant_row_scene``): same centres,
    opacity 0.5 and features; tangent scales = the core's isotropic scale, random orientations."""
    from octosplat.splat.rasterizer.testing import plant_row_scene

    scene = plant_row_scene(n, width, height, d=d, seed=seed, dtype=dtype)
    g = torch.Generator().manual_seed(seed + 1)
    scene["quats"] = torch.randn(n, 4, generator=g, dtype=torch.float64).to(dtype)
    scene["scales"] = scene["scales"][:, :2].contiguous()
    return scene
