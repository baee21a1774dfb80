"""Synthetic surfel scenes for the surfel rasterizer's tests and benchmark (deterministic, seeded)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from octosplat.core.geometry import invert, look_at
from octosplat.splat.rasterizer.testing import pinhole_K


def viewmat_looking_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> torch.Tensor:
    """[4, 4] float64 world-to-camera transform (OpenCV axes) of a camera at ``eye`` facing ``target``."""
    return torch.from_numpy(invert(look_at(np.array(eye), np.array(target))))


def camera_to_world(p_cam: torch.Tensor, viewmat: torch.Tensor) -> torch.Tensor:
    """[N, 3] camera-frame points -> world frame, for the world-to-camera ``viewmat``."""
    T_world_cam = torch.linalg.inv(viewmat)
    return p_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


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

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=g, dtype=torch.float64)

    z = uniform(*depth_range, n)
    u = uniform(-(spread - 1) / 2 * width, (spread + 1) / 2 * width, n)
    v = uniform(-(spread - 1) / 2 * height, (spread + 1) / 2 * height, n)
    p_cam = torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], dim=-1)
    scene = {
        "means": camera_to_world(p_cam, viewmat),
        "quats": torch.randn(n, 4, generator=g, dtype=torch.float64),
        "scales": torch.exp(uniform(math.log(scale_range[0]), math.log(scale_range[1]), n, 2)),
        "opacities": uniform(*opacity_range, n),
        "features": torch.rand(n, d, generator=g, dtype=torch.float64),
        "viewmat": viewmat,
        "K": K,
        "width": width,
        "height": height,
    }
    return {k: (v.to(dtype) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}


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
