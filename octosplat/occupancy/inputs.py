"""Checks of raw array inputs to occupancy maps: depth images, labels, confidences and rays.

Each check returns the array in the dtype the kernels expect or raises a ValidationError that
names the field, the value and what was expected. Bad pixels are not errors (maps count them).
"""

from __future__ import annotations

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.types import CameraIntrinsics, measured_depth


def check_depth(depth: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """``depth`` as contiguous [H, W] float32 matching ``intrinsics``, NaN where not :func:`valid_depth`."""
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ValidationError("intrinsics", type(intrinsics).__name__, "CameraIntrinsics")
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValidationError("depth", f"shape {d.shape}", "[H, W] z-depth in metres")
    if not np.issubdtype(d.dtype, np.floating):
        raise ValidationError("depth", f"dtype {d.dtype}", "floating-point metres")
    if (intrinsics.width, intrinsics.height) != (d.shape[1], d.shape[0]):
        raise ValidationError(
            "intrinsics",
            f"{intrinsics.width}x{intrinsics.height}",
            f"the depth size {d.shape[1]}x{d.shape[0]}",
        )
    return measured_depth(d)


def check_semantics(
    labels: np.ndarray | None,
    confidence: np.ndarray | None,
    shape: tuple[int, ...],
    num_classes: int,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Labels as contiguous int64 in [0, C) and confidence as float32 in [0, 1], both of ``shape``."""
    lab = None
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != tuple(shape):
            raise ValidationError("labels", f"shape {lab.shape}", f"{list(shape)}")
        if not np.issubdtype(lab.dtype, np.integer):
            raise ValidationError("labels", f"dtype {lab.dtype}", "integer class ids")
        if lab.size and (lab.min() < 0 or lab.max() >= num_classes):
            raise ValidationError(
                "labels", f"values in [{lab.min()}, {lab.max()}]", f"ids in [0, {num_classes - 1}]"
            )
        lab = np.ascontiguousarray(lab, dtype=np.int64)
    conf = None
    if confidence is not None:
        conf = np.asarray(confidence)
        if conf.shape != tuple(shape):
            raise ValidationError("confidence", f"shape {conf.shape}", f"{list(shape)}")
        if not np.issubdtype(conf.dtype, np.floating) or not np.all(np.isfinite(conf)):
            raise ValidationError("confidence", f"dtype {conf.dtype} or non-finite values", "finite floats")
        if conf.size and (conf.min() < 0.0 or conf.max() > 1.0):
            raise ValidationError("confidence", f"values in [{conf.min()}, {conf.max()}]", "values in [0, 1]")
        conf = np.ascontiguousarray(conf, dtype=np.float32)
    return lab, conf


def check_rays(
    origins: np.ndarray, directions: np.ndarray, max_range: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Origins [R, 3], unit directions [R, 3] and ranges [R] as contiguous float64.

    Raises:
        ValidationError: for mismatched shapes, non-finite values, zero directions or a negative
            or non-finite range.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    if o.ndim == 1:
        o = np.broadcast_to(o, d.shape if d.ndim == 2 else (1, 3))
    if o.ndim != 2 or o.shape[1] != 3:
        raise ValidationError("origins", f"shape {o.shape}", "[R, 3] metres")
    if d.shape != o.shape:
        raise ValidationError("directions", f"shape {d.shape}", f"the shape of origins {o.shape}")
    if not np.all(np.isfinite(o)):
        raise ValidationError("origins", "non-finite values", "finite positions")
    norm = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValidationError("directions", "zero or non-finite rows", "finite non-zero directions")
    t = np.broadcast_to(np.asarray(max_range, dtype=np.float64), (len(o),))
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValidationError(
            "max_range", f"{np.asarray(max_range).ravel()[:4]}", "finite ranges >= 0 in metres"
        )
    return np.ascontiguousarray(o), np.ascontiguousarray(d / norm[:, None]), np.ascontiguousarray(t)
