"""Which unknown voxels a camera would see: the voxel sets behind ``PlanningContext.voxels``.

Rays over a coarse image grid are cast through the occupancy map; a view informs about the
unknown voxels its rays cross before the first occupied one. Read only; nothing is scored here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from octosplat.core.interfaces import UNKNOWN, OccupancyMap
from octosplat.core.types import CameraIntrinsics, Viewpoint

_KEY_OFFSET = 1 << 20


def ray_directions(intrinsics: CameraIntrinsics, nx: int, ny: int) -> np.ndarray:
    """[nx * ny, 3] unit camera-frame directions (OpenCV axes) through an even grid of image points."""
    u = (np.arange(nx) + 0.5) * intrinsics.width / nx
    v = (np.arange(ny) + 0.5) * intrinsics.height / ny
    U, V = np.meshgrid(u, v)
    d = np.stack(
        [(U - intrinsics.cx) / intrinsics.fx, (V - intrinsics.cy) / intrinsics.fy, np.ones_like(U)], -1
    )
    d = d.reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def informative_voxels(
    occupancy: OccupancyMap,
    viewpoints: Sequence[Viewpoint],
    intrinsics: CameraIntrinsics,
    rays: tuple[int, int] = (8, 6),
    max_range: float = 1.0,
) -> list[np.ndarray]:
    """Per viewpoint, the sorted int64 ids of the unknown voxels its rays cross before the first
    occupied voxel (a coarse ``rays`` grid over the image, up to ``max_range`` metres)."""
    if not viewpoints:
        return []
    d_cam = ray_directions(intrinsics, *rays)
    T = np.stack([np.asarray(vp.T_world_cam, dtype=np.float64) for vp in viewpoints])
    dirs = np.einsum("nij,rj->nri", T[:, :3, :3], d_cam).reshape(-1, 3)
    origins = np.repeat(T[:, :3, 3], len(d_cam), axis=0)
    runs = occupancy.cast(origins, dirs, max_range)
    res = float(occupancy.resolution)
    keys = np.floor(np.asarray(runs.centers) / res).astype(np.int64) + _KEY_OFFSET
    ids = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    unknown = np.asarray(runs.state) == UNKNOWN
    per_ray = len(d_cam)
    out = []
    for i in range(len(viewpoints)):
        lo, hi = runs.offsets[i * per_ray], runs.offsets[(i + 1) * per_ray]
        out.append(np.unique(ids[lo:hi][unknown[lo:hi]]))
    return out


__all__ = ["informative_voxels", "ray_directions"]
