"""Ray grids for gain metrics: which rays a candidate camera casts, and what each ray stands for.

A candidate casts a regular grid of rays over a rectangle of its normalised image plane (the
whole field of view, or the projection of a target's box). The grid is dense enough that
neighbouring rays are at most ``resolution / rays_per_voxel`` apart at a reference depth, so the
number of rays follows the map's resolution instead of being fixed (at 0.05 m a fixed pixel
stride leaves a handful of rays per view). Each ray carries its solid angle; a voxel crossing at
distance ``t`` along a unit ray ``d`` then stands for ``omega * t^2 / (resolution^2 * |d|_1)``
voxels, which makes ray sums estimates of visible voxel counts that do not depend on how many
rays were cast. This module builds rays; it reads no map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octosplat.core.types import CameraIntrinsics

DEFAULT_HFOV_DEG = 60.0
"""Field of view used when neither the gain's config nor the pipeline names a camera."""


@dataclass(frozen=True)
class FieldOfView:
    """Half-extents of the normalised image plane (``x / z``, ``y / z``), OpenCV camera axes.

    Attributes:
        x_min, x_max: horizontal extent, ``(u - cx) / fx`` at the image borders.
        y_min, y_max: vertical extent, ``(v - cy) / fy`` at the image borders.
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @classmethod
    def from_intrinsics(cls, k: CameraIntrinsics) -> FieldOfView:
        """The field of view of a pinhole camera (image borders, not pixel centres)."""
        return cls(-k.cx / k.fx, (k.width - k.cx) / k.fx, -k.cy / k.fy, (k.height - k.cy) / k.fy)

    @classmethod
    def from_degrees(cls, hfov_deg: float, vfov_deg: float) -> FieldOfView:
        """A centred field of view from full horizontal and vertical angles in degrees."""
        tx, ty = np.tan(np.deg2rad(hfov_deg) / 2.0), np.tan(np.deg2rad(vfov_deg) / 2.0)
        return cls(-float(tx), float(tx), -float(ty), float(ty))


@dataclass
class RayGrid:
    """Rays of several cameras, flattened.

    Attributes:
        origins: [R, 3] float64 camera centres, metres (world).
        directions: [R, 3] float64 unit directions (world).
        solid_angle: [R] float64 steradians each ray stands for.
        ranges: [R] float64 ray lengths, metres.
        view: [R] int64 index of the camera each ray belongs to.
    """

    origins: np.ndarray
    directions: np.ndarray
    solid_angle: np.ndarray
    ranges: np.ndarray
    view: np.ndarray


def rays_per_side(extent: float, depth: float, spacing: float, lo: int, hi: int) -> int:
    """Rays along one image axis so that rays are ``spacing`` m apart at ``depth`` m, in [lo, hi]."""
    n = int(np.ceil(extent * depth / max(spacing, 1e-9)))
    return int(np.clip(n, lo, hi))


def plane_grid(x0: float, x1: float, y0: float, y1: float, nx: int, ny: int) -> tuple[np.ndarray, float]:
    """Cell centres [nx * ny, 2] of a regular grid over ``[x0, x1] x [y0, y1]`` and the cell area."""
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    X, Y = np.meshgrid(xs, ys)
    return np.stack([X.ravel(), Y.ravel()], axis=1), (x1 - x0) * (y1 - y0) / (nx * ny)


def camera_rays(
    T_world_cam: np.ndarray, plane: np.ndarray, cell_area: float
) -> tuple[np.ndarray, np.ndarray]:
    """World unit directions [N, 3] and solid angles [N] of normalised-plane cells [N, 2].

    A cell of area ``a`` at ``(x, y)`` subtends ``a * cos^3(theta)`` steradians,
    ``cos(theta) = 1 / sqrt(1 + x^2 + y^2)``.
    """
    d = np.concatenate([plane, np.ones((len(plane), 1))], axis=1)
    norm = np.linalg.norm(d, axis=1)
    d_world = (d / norm[:, None]) @ np.asarray(T_world_cam)[:3, :3].T
    return d_world, cell_area / norm**3


def box_on_plane(T_world_cam: np.ndarray, lo: np.ndarray, hi: np.ndarray, fov: FieldOfView) -> tuple | None:
    """The rectangle ``(x0, x1, y0, y1)`` the box ``[lo, hi]`` covers on the normalised plane.

    Clipped to ``fov``. Returns the whole field of view when a corner lies behind the camera, and
    None when the box is entirely behind it or outside the field of view.
    """
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    T = np.asarray(T_world_cam)
    cam = (corners - T[:3, 3]) @ T[:3, :3]
    if np.all(cam[:, 2] <= 1e-6):
        return None
    if np.any(cam[:, 2] <= 1e-6):
        return fov.x_min, fov.x_max, fov.y_min, fov.y_max
    x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    x0, x1 = max(x.min(), fov.x_min), min(x.max(), fov.x_max)
    y0, y1 = max(y.min(), fov.y_min), min(y.max(), fov.y_max)
    if x1 <= x0 or y1 <= y0:
        return None
    return float(x0), float(x1), float(y0), float(y1)


def crossing_weights(
    runs_centers: np.ndarray, ray_of: np.ndarray, grid: RayGrid, resolution: float
) -> np.ndarray:
    """[V] voxels each ray-voxel crossing stands for: ``omega t^2 / (resolution^2 |d|_1)``.

    Args:
        runs_centers: [V] voxel centres [V, 3] of the crossings.
        ray_of: [V] ray index of each crossing.
        grid: the rays that were cast.
        resolution: voxel edge, metres.
    """
    v = runs_centers - grid.origins[ray_of]
    t2 = np.einsum("ij,ij->i", v, v)
    per_ray = grid.solid_angle / (resolution * resolution * np.abs(grid.directions).sum(axis=1))
    return per_ray[ray_of] * t2
