"""Surfels from a depth image: per-pixel normals, tangent frames, footprint scales, quaternions.

Pure functions of tensors (camera frame, OpenCV axes: x right, y down, z forward; pixel (u, v)
has its centre at (u + 0.5, v + 0.5)); no rendering, no parameters.

* Normals come from finite differences of the back-projected points at the mapping resolution,
  per image axis the central difference where both neighbours hold a depth on the same surface
  (relative depth step at most :data:`MAX_DEPTH_STEP`), else the one-sided difference to the
  neighbour that does; pixels with no usable neighbour along an axis face the camera. The
  normal is oriented towards the camera.
* The disk's normal is that normal; its first tangent ``t_u`` points along the steepest tilt
  (the ray projected onto the disk plane), ``t_v = n x t_u``.
* Scales are the pixel's footprint on the surface: ``z / mean(fx, fy)`` along ``t_v`` and that
  divided by ``|cos|`` of the ray-to-normal angle along ``t_u`` (the pixel stretched over a tilted
  surface), the cosine clamped to at least :data:`MIN_FOOTPRINT_COS`.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from octosplat_surfel2d.losses import depth_to_points

__all__ = [
    "MAX_DEPTH_STEP",
    "MIN_FOOTPRINT_COS",
    "depth_normals",
    "rotmat_to_quat",
    "surfel_frames",
]

MAX_DEPTH_STEP: float = 0.05
"""Largest relative depth step ``|z_neighbour - z| / z`` between neighbours of one surface."""

MIN_FOOTPRINT_COS: float = 0.5
"""Lower bound of ``|cos|`` (ray to normal) in the footprint stretch: at most 2x, so a normal
that depth noise tilts towards grazing cannot grow a disk far beyond its pixel."""


def _neighbour(t: Tensor, dim: int, step: int) -> Tensor:
    """``t`` shifted so that entry i holds entry i + ``step`` along ``dim`` (0 beyond the border)."""
    out = torch.zeros_like(t)
    n = t.shape[dim]
    if step > 0:
        out.narrow(dim, 0, n - step).copy_(t.narrow(dim, step, n - step))
    else:
        out.narrow(dim, -step, n + step).copy_(t.narrow(dim, 0, n + step))
    return out


def _axis_difference(points: Tensor, depth: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    """Difference of ``points`` [H, W, 3] along image axis ``dim`` (0 rows, 1 columns) and [H, W]
    whether it exists."""
    z_next, z_prev = _neighbour(depth, dim, 1), _neighbour(depth, dim, -1)
    here = depth > 0
    ok_next = here & (z_next > 0) & ((z_next - depth).abs() <= MAX_DEPTH_STEP * depth)
    ok_prev = here & (z_prev > 0) & ((z_prev - depth).abs() <= MAX_DEPTH_STEP * depth)
    p_next, p_prev = _neighbour(points, dim, 1), _neighbour(points, dim, -1)
    one_sided = torch.where(
        ok_next[..., None], p_next - points, torch.where(ok_prev[..., None], points - p_prev, 0.0)
    )
    diff = torch.where((ok_next & ok_prev)[..., None], p_next - p_prev, one_sided)
    return diff, ok_next | ok_prev


def depth_normals(depth: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Unit surface normals of a depth image, facing the camera.

    Args:
        depth: [H, W] camera z, metres; 0 (or less) where there is no measurement.
        K: [3, 3] pixel intrinsics (fx, fy, cx, cy used).

    Returns:
        ([H, W, 3] unit normals in the camera frame, [H, W] bool whether the normal comes from
        the depth). Pixels without a usable neighbour along both axes (isolated, on depth edges)
        and pixels without depth face the camera: ``-ray / |ray|``.
    """
    depth = depth.clamp(min=0.0)
    points = depth_to_points(depth, K)
    dx, has_x = _axis_difference(points, depth, 1)
    dy, has_y = _axis_difference(points, depth, 0)
    cross = torch.linalg.cross(dy, dx, dim=-1)
    norm = cross.norm(dim=-1)
    rays = F.normalize(depth_to_points(torch.ones_like(depth), K), dim=-1)
    ok = has_x & has_y & (norm > 1e-12) & torch.isfinite(norm)
    normals = torch.where(ok[..., None], cross / norm.clamp(min=1e-12)[..., None], -rays)
    facing = torch.where((normals * rays).sum(-1) > 0, -1.0, 1.0).to(normals)
    return normals * facing[..., None], ok


def surfel_frames(normals: Tensor, rays: Tensor) -> tuple[Tensor, Tensor]:
    """Tangent frames of disks with the given normals, and their footprint stretch.

    Args:
        normals: [M, 3] unit normals (any frame).
        rays: [M, 3] unit viewing rays in the same frame.

    Returns:
        ([M, 3, 3] rotations with columns t_u, t_v, n (right-handed), [M] stretch
        ``1 / max(|ray . n|, MIN_FOOTPRINT_COS)`` of the footprint along ``t_u``).
    """
    cos = (rays * normals).sum(-1, keepdim=True)
    t_u = rays - cos * normals
    # face-on disks: any tangent, from the world axis least aligned with the normal
    axes = torch.eye(3, dtype=normals.dtype, device=normals.device)
    least = axes[normals.abs().argmin(dim=-1)]
    fallback = torch.linalg.cross(normals, least, dim=-1)
    t_u = torch.where(t_u.norm(dim=-1, keepdim=True) > 1e-6, t_u, fallback)
    t_u = F.normalize(t_u, dim=-1)
    t_v = torch.linalg.cross(normals, t_u, dim=-1)
    stretch = 1.0 / cos[:, 0].abs().clamp(min=MIN_FOOTPRINT_COS)
    return torch.stack([t_u, t_v, normals], dim=-1), stretch


def rotmat_to_quat(R: Tensor) -> Tensor:
    """[M, 3, 3] rotation matrices -> [M, 4] unit wxyz quaternions with ``w >= 0``.

    The inverse of ``octosplat.splat.rasterizer.reference.quat_to_rotmat`` (Shepperd's method:
    from the largest of 4w^2, 4x^2, 4y^2, 4z^2, so no branch divides by a small number).
    """
    m = R
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    wx, wy, wz = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    xy, xz, yz = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    xx = 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2]
    yy = 1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2]
    zz = 1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]
    # row r is 4 q_r times (w, x, y, z): its diagonal entry is 4 q_r^2
    candidates = torch.stack(
        [
            torch.stack([1 + tr, wx, wy, wz], -1),
            torch.stack([wx, xx, xy, xz], -1),
            torch.stack([wy, xy, yy, yz], -1),
            torch.stack([wz, xz, yz, zz], -1),
        ],
        dim=1,
    )
    diagonal = torch.diagonal(candidates, dim1=1, dim2=2)
    best = diagonal.argmax(dim=1)
    q = F.normalize(candidates[torch.arange(len(m), device=m.device), best], dim=-1)
    return torch.where(q[:, :1] < 0, -q, q)
