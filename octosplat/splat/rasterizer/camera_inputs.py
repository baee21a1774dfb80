"""Checks and normalises a rasterizer's camera arguments (viewmat, K, image size, near/far planes).

Shared by every rasterizer that renders one pinhole camera (the core's 3D Gaussians and the
plugins' own primitives), so all of them reject a bad camera with the same
:class:`~octosplat.core.errors.ValidationError`, naming the argument and its value.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError


class CameraInputs(NamedTuple):
    """A validated pinhole camera.

    Attributes:
        viewmat: [4, 4] world-to-camera transform, OpenCV camera axes, detached, in the
            primitives' dtype and device.
        K: [3, 3] pixel intrinsics with fx > 0 and fy > 0, detached, same dtype and device.
        width: image width, px.
        height: image height, px.
        near: near plane, metres (camera z), finite and > 0.
        far: far plane, metres (camera z), > near.
    """

    viewmat: Tensor
    K: Tensor
    width: int
    height: int
    near: float
    far: float


def check_tensor(name: str, value: object) -> Tensor:
    """Return ``value`` if it is a floating point tensor.

    Raises:
        ValidationError: on ``name`` when it is not a tensor, on ``name.dtype`` when it is not
            floating point.
    """
    if not isinstance(value, Tensor):
        raise ValidationError(name, type(value).__name__, "a torch.Tensor")
    if not value.is_floating_point():
        raise ValidationError(f"{name}.dtype", value.dtype, "a floating point dtype")
    return value


def validate_camera(
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    near: float,
    far: float,
    *,
    dtype: torch.dtype,
    device: torch.device,
) -> CameraInputs:
    """Check the camera of one render and move ``viewmat`` and ``K`` to ``dtype`` and ``device``.

    Args:
        viewmat: [4, 4] world-to-camera transform, finite.
        K: [3, 3] pixel intrinsics, finite, fx = K[0, 0] > 0 and fy = K[1, 1] > 0.
        width: image width, a positive int (px; a bool is refused).
        height: image height, a positive int (px).
        near: near plane, metres, finite and > 0.
        far: far plane, metres, > near.
        dtype: dtype of the primitives (``means``).
        device: device of the primitives.

    Raises:
        ValidationError: naming the first offending argument, in the order above.
    """
    viewmat = check_tensor("viewmat", viewmat)
    if tuple(viewmat.shape) != (4, 4):
        raise ValidationError("viewmat.shape", tuple(viewmat.shape), "[4, 4]")
    K = check_tensor("K", K)
    if tuple(K.shape) != (3, 3):
        raise ValidationError("K.shape", tuple(K.shape), "[3, 3]")
    viewmat = viewmat.detach().to(device=device, dtype=dtype)
    K = K.detach().to(device=device, dtype=dtype)
    if not bool(torch.isfinite(viewmat).all()):
        raise ValidationError("viewmat", viewmat.tolist(), "finite values")
    if not bool(torch.isfinite(K).all()) or float(K[0, 0]) <= 0 or float(K[1, 1]) <= 0:
        raise ValidationError("K", K.tolist(), "finite values with fx > 0 and fy > 0")
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValidationError(name, value, "a positive int (pixels)")
    near_f, far_f = float(near), float(far)
    if not (math.isfinite(near_f) and near_f > 0):
        raise ValidationError("near", near, "a finite value > 0 (metres)")
    if not (far_f > near_f):
        raise ValidationError("far", far, f"a value > near = {near_f} (metres)")
    return CameraInputs(viewmat, K, width, height, near_f, far_f)
