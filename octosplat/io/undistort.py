"""Lens distortion of recorded cameras: the OpenCV plumb_bob / rational_polynomial model.

Recorded ``sensor_msgs/CameraInfo`` may describe raw (distorted) images. The mapping pipeline
needs pinhole images, so :class:`Undistorter` resamples colour, depth, labels and confidence to
the pinhole camera with the same ``K`` (no new camera matrix, no rectification rotation):

* For each output pixel centre ``(u + 0.5, v + 0.5)`` the normalised pinhole coordinate
  ``x = (u + 0.5 - cx) / fx`` (the project's pixel-centre convention) is mapped through the
  forward model :func:`distort` to the raw image, which is sampled there.
* Colour is sampled bilinearly; depth, labels and confidence with the nearest raw pixel (no depth
  is mixed across an edge, labels stay labels). Pixels that map outside the raw image get colour
  0, depth 0 (no measurement), label 0 and confidence 0.
* :func:`undistort_points` inverts the forward model by fixed-point iteration (as OpenCV's
  ``undistortPoints``), for points and for tests.

Coefficients follow ROS / OpenCV order: plumb_bob ``[k1, k2, p1, p2, k3]``, rational_polynomial
``[k1, k2, p1, p2, k3, k4, k5, k6]`` (shorter vectors are zero-padded).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.types import CameraIntrinsics

MODELS = ("plumb_bob", "rational_polynomial")
"""Distortion models that can be undistorted."""

__all__ = ["MODELS", "Distortion", "Undistorter", "distort", "undistort_points"]


@dataclass(frozen=True)
class Distortion:
    """A camera's lens distortion.

    Attributes:
        model: ``plumb_bob`` or ``rational_polynomial``.
        coefficients: ``(k1, k2, p1, p2, k3, k4, k5, k6)``, zero-padded.
    """

    model: str
    coefficients: tuple[float, ...]

    @classmethod
    def from_camera_info(cls, model: str, d: np.ndarray) -> Distortion | None:
        """The distortion of a CameraInfo's ``distortion_model`` and ``d``; None when all are zero.

        Raises:
            ValidationError: naming ``camera_info.d`` for a model that cannot be undistorted, too
                many coefficients, or non-finite values.
        """
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        if not d.size or not np.any(d != 0):
            return None
        values = [float(v) for v in d]
        if not np.all(np.isfinite(d)):
            raise ValidationError("camera_info.d", values, "finite distortion coefficients")
        if model not in MODELS:
            raise ValidationError(
                "camera_info.d",
                f"{values} with distortion_model {model!r}",
                f"zero coefficients (rectified images) or a {' / '.join(MODELS)} model",
            )
        limit = 5 if model == "plumb_bob" else 8
        if d.size > limit:
            raise ValidationError("camera_info.d", values, f"at most {limit} {model} coefficients")
        return cls(model, tuple(np.pad(d, (0, 8 - d.size)).tolist()))


def distort(x: np.ndarray, y: np.ndarray, c: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Forward model: normalised pinhole coordinates to normalised raw (distorted) coordinates.

    Args:
        x, y: [...] normalised coordinates (``X / Z``, ``Y / Z``).
        c: ``(k1, k2, p1, p2, k3, k4, k5, k6)``.

    Returns:
        ``(xd, yd)`` of the same shape.
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def undistort_points(
    xd: np.ndarray, yd: np.ndarray, c: tuple[float, ...], iterations: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse model by fixed-point iteration: normalised raw coordinates to pinhole ones.

    Args:
        xd, yd: [...] normalised distorted coordinates.
        c: ``(k1, k2, p1, p2, k3, k4, k5, k6)``.
        iterations: fixed-point steps (converges for the moderate distortion of real lenses).

    Returns:
        ``(x, y)`` with ``distort(x, y, c) ~= (xd, yd)``.
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    x, y = np.array(xd, dtype=np.float64), np.array(yd, dtype=np.float64)
    for _ in range(iterations):
        r2 = x * x + y * y
        inv_radial = (1 + r2 * (k4 + r2 * (k5 + r2 * k6))) / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) * inv_radial, (yd - dy) * inv_radial
    return x, y


class Undistorter:
    """Resamples raw images of one camera to its pinhole model (see the module docstring).

    Args:
        intrinsics: the camera's ``K`` (project convention: principal point in pixel-edge units).
        distortion: its lens distortion.
    """

    def __init__(self, intrinsics: CameraIntrinsics, distortion: Distortion) -> None:
        self.intrinsics = intrinsics
        self.distortion = distortion
        k = intrinsics
        H, W = k.height, k.width
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        xd, yd = distort((u + 0.5 - k.cx) / k.fx, (v + 0.5 - k.cy) / k.fy, distortion.coefficients)
        # continuous raw position in pixel-index units (pixel i has its centre at i)
        self._su = xd * k.fx + k.cx - 0.5
        self._sv = yd * k.fy + k.cy - 0.5
        self.inside = (self._su > -0.5) & (self._su < W - 0.5) & (self._sv > -0.5) & (self._sv < H - 0.5)
        self._nu = np.clip(np.rint(self._su), 0, W - 1).astype(np.intp)
        self._nv = np.clip(np.rint(self._sv), 0, H - 1).astype(np.intp)

    def _check(self, name: str, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a)
        if a.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            size = f"[{self.intrinsics.height}, {self.intrinsics.width}, ...] as camera_info"
            raise ValidationError(name, f"shape {a.shape}", size)
        return a

    def nearest(self, a: np.ndarray, name: str = "image", fill: float = 0) -> np.ndarray:
        """[H, W, ...] ``a`` sampled at the nearest raw pixel (depth, labels, confidence)."""
        a = self._check(name, a)
        out = a[self._nv, self._nu]
        out[~self.inside] = fill
        return out

    def bilinear(self, a: np.ndarray, name: str = "rgb") -> np.ndarray:
        """[H, W, C] ``a`` sampled bilinearly (colour), in ``a``'s dtype (uint8 rounded)."""
        a = self._check(name, a)
        H, W = a.shape[:2]
        su, sv = np.clip(self._su, 0, W - 1), np.clip(self._sv, 0, H - 1)
        u0 = np.minimum(np.floor(su).astype(np.intp), W - 2) if W > 1 else np.zeros_like(su, np.intp)
        v0 = np.minimum(np.floor(sv).astype(np.intp), H - 2) if H > 1 else np.zeros_like(sv, np.intp)
        u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
        fu, fv = (su - u0)[..., None], (sv - v0)[..., None]
        f = a.astype(np.float64)
        top = f[v0, u0] * (1 - fu) + f[v0, u1] * fu
        out = top * (1 - fv) + (f[v1, u0] * (1 - fu) + f[v1, u1] * fu) * fv
        out[~self.inside] = 0
        if np.issubdtype(a.dtype, np.integer):
            info = np.iinfo(a.dtype)
            return np.clip(np.rint(out), info.min, info.max).astype(a.dtype)
        return out.astype(a.dtype)
