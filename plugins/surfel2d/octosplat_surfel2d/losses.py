"""2DGS geometry regularisers on rendered surfel images: normal consistency and depth distortion.

Pure functions of rendered images (camera frame, OpenCV axes); no rendering, no parameters.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from octosplat.core.errors import ValidationError


def _check_image(name: str, value: Tensor, channels: int | None) -> None:
    want_ndim = 2 if channels is None else 3
    if value.ndim != want_ndim or (channels is not None and value.shape[-1] != channels):
        raise ValidationError(
            f"{name}.shape", tuple(value.shape), "[H, W]" if channels is None else f"[H, W, {channels}]"
        )


def depth_to_points(depth: Tensor, K: Tensor) -> Tensor:
    """Back-project a depth image through pixel centres.

    Args:
        depth: [H, W] camera z, metres.
        K: [3, 3] pixel intrinsics (fx, fy, cx, cy used).

    Returns:
        [H, W, 3] camera-frame points, metres.
    """
    _check_image("depth", depth, None)
    h, w = depth.shape
    K = K.to(depth)
    ys, xs = torch.meshgrid(
        torch.arange(h, dtype=depth.dtype, device=depth.device) + 0.5,
        torch.arange(w, dtype=depth.dtype, device=depth.device) + 0.5,
        indexing="ij",
    )
    rays = torch.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], torch.ones_like(xs)], dim=-1)
    return rays * depth[..., None]


def depth_to_normals(depth: Tensor, K: Tensor) -> Tensor:
    """Surface normals of a depth image from central differences of its back-projected points.

    ``n = normalize((P[y+1] - P[y-1]) x (P[x+1] - P[x-1]))``, oriented towards the camera (for
    OpenCV axes this order gives ``n_z < 0`` on a surface facing the camera). Border pixels are 0.

    Args:
        depth: [H, W] camera z, metres (2DGS uses the expected depth ``depth / alpha``).
        K: [3, 3] pixel intrinsics.

    Returns:
        [H, W, 3] unit normals in the camera frame; zero on the image border.
    """
    p = depth_to_points(depth, K)
    out = torch.zeros_like(p)
    if depth.shape[0] < 3 or depth.shape[1] < 3:
        return out
    dx = p[1:-1, 2:] - p[1:-1, :-2]
    dy = p[2:, 1:-1] - p[:-2, 1:-1]
    out[1:-1, 1:-1] = F.normalize(torch.linalg.cross(dy, dx, dim=-1), dim=-1)
    return out


def normal_consistency_map(normals: Tensor, depth: Tensor, alpha: Tensor, K: Tensor) -> Tensor:
    """Per-pixel 2DGS normal consistency ``1 - <n_rendered, N(depth) * alpha.detach()>``.

    Args:
        normals: [H, W, 3] rendered ``sum_i w_i n_i``, camera frame.
        depth: [H, W] depth the surface normals come from, metres (usually the expected depth).
        alpha: [H, W] rendered silhouette (detached here, as 2DGS).
        K: [3, 3] pixel intrinsics.

    Returns:
        [H, W] values in [0, 2]; 1 on the border, where no depth normal exists.
    """
    _check_image("normals", normals, 3)
    _check_image("alpha", alpha, None)
    if normals.shape[:2] != depth.shape or alpha.shape != depth.shape:
        raise ValidationError(
            "depth.shape", tuple(depth.shape), f"{tuple(normals.shape[:2])} like normals and alpha"
        )
    surface = depth_to_normals(depth, K) * alpha.detach()[..., None]
    return 1.0 - (normals * surface).sum(dim=-1)


def normal_consistency_loss(
    normals: Tensor, depth: Tensor, alpha: Tensor, K: Tensor, mask: Tensor | None = None
) -> Tensor:
    """Mean of :func:`normal_consistency_map` over the interior pixels (and ``mask`` [H, W] bool)."""
    values = normal_consistency_map(normals, depth, alpha, K)
    keep = torch.zeros_like(values, dtype=torch.bool)
    keep[1:-1, 1:-1] = True
    if mask is not None:
        keep &= mask
    return values[keep].mean() if bool(keep.any()) else values.sum() * 0.0


def depth_distortion_loss(distortion: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean of the rendered distortion map [H, W] (``SurfelOutput.distortion``, m^2), over ``mask``."""
    _check_image("distortion", distortion, None)
    if mask is None:
        return distortion.mean()
    return distortion[mask].mean() if bool(mask.any()) else distortion.sum() * 0.0
