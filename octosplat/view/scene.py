"""Scene geometry for the map viewer, as pure functions from map data to arrays.

Everything here is numpy in, numpy out: Gaussian covariances, class and gain colours, camera
orientations as quaternions, paths as line segments and fruit label texts. It imports no viewer
and draws nothing, so it is tested without a browser.
"""

from __future__ import annotations

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import UNCERTAIN_CLASS
from octosplat.core.types import SemanticClass

CLASS_RGB: dict[int, tuple[int, int, int]] = {
    int(SemanticClass.BACKGROUND): (140, 140, 140),
    int(SemanticClass.FRUIT): (230, 40, 40),
    int(SemanticClass.LEAF): (40, 170, 60),
    UNCERTAIN_CLASS: (150, 80, 200),
}
"""uint8 RGB per class id: background grey, fruit red, leaf green, uncertain purple."""

UNKNOWN_CLASS_RGB = (255, 255, 255)
"""Colour of a class id :data:`CLASS_RGB` does not name (a plugin's own class)."""


def _as_points(name: str, points: np.ndarray) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValidationError(name, f"shape {arr.shape}", "[N, 3] points")
    return arr


def class_colors(labels: np.ndarray) -> np.ndarray:
    """[N] integer class ids -> [N, 3] uint8 RGB (:data:`CLASS_RGB`)."""
    lab = np.asarray(labels).reshape(-1)
    if lab.size and not np.issubdtype(lab.dtype, np.integer):
        raise ValidationError("labels", f"dtype {lab.dtype}", "integer class ids")
    out = np.empty((len(lab), 3), dtype=np.uint8)
    out[:] = UNKNOWN_CLASS_RGB
    for cls, rgb in CLASS_RGB.items():
        out[lab == cls] = rgb
    return out


def quat_to_matrix(quats: np.ndarray) -> np.ndarray:
    """[N, 4] wxyz quaternions (any norm) -> [N, 3, 3] rotation matrices.

    Raises:
        ValidationError: on a wrong shape or a zero-length quaternion.
    """
    q = np.asarray(quats, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValidationError("quats", f"shape {q.shape}", "[N, 4] wxyz quaternions")
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValidationError("quats", "a zero-length quaternion", "non-zero quaternions")
    w, x, y, z = (q / norm).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """[N, 3, 3] (or [3, 3]) rotation matrices -> [N, 4] (or [4]) unit wxyz quaternions, w >= 0."""
    M = np.asarray(R, dtype=np.float64)
    single = M.ndim == 2
    M = M.reshape(-1, 3, 3)
    # Shepperd's method: pivot on the largest of the four squared components.
    diag = np.stack(
        [
            1 + M[:, 0, 0] + M[:, 1, 1] + M[:, 2, 2],
            1 + M[:, 0, 0] - M[:, 1, 1] - M[:, 2, 2],
            1 - M[:, 0, 0] + M[:, 1, 1] - M[:, 2, 2],
            1 - M[:, 0, 0] - M[:, 1, 1] + M[:, 2, 2],
        ],
        axis=1,
    )
    k = np.argmax(diag, axis=1)
    q = np.empty((len(M), 4))
    for i in range(len(M)):
        m, s = M[i], 2.0 * np.sqrt(max(diag[i, k[i]], 1e-300))
        if k[i] == 0:
            q[i] = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif k[i] == 1:
            q[i] = [(m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif k[i] == 2:
            q[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s]
        else:
            q[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q[0] if single else q


def gaussian_covariances(log_scales: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """World covariances R diag(s^2) R^T of 3D Gaussians.

    Args:
        log_scales: [N, 3] log standard deviations along the Gaussian's axes, metres.
        quats: [N, 4] wxyz rotations of those axes into the world (any norm).

    Returns:
        [N, 3, 3] float32 symmetric covariances, square metres.
    """
    s = np.asarray(log_scales, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValidationError("log_scales", f"shape {s.shape}", "[N, 3] log standard deviations")
    if len(quats) != len(s):
        raise ValidationError("quats", f"{len(quats)} rows", f"{len(s)} rows, one per Gaussian")
    R = quat_to_matrix(quats) if len(s) else np.zeros((0, 3, 3))
    var = np.exp(2.0 * np.clip(s, -30.0, 10.0))
    cov = np.einsum("nij,nj,nkj->nik", R, var, R)
    return cov.astype(np.float32)


def camera_orientations(T_world_cams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[K, 4, 4] camera poses (OpenCV axes to world) -> ([K, 4] wxyz, [K, 3] positions in metres).

    The viewer's frustums use the same OpenCV convention (+Z forward, +X right, +Y down).
    """
    T = np.asarray(T_world_cams, dtype=np.float64)
    if T.size == 0:
        return np.zeros((0, 4)), np.zeros((0, 3))
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValidationError("T_world_cams", f"shape {T.shape}", "[K, 4, 4] camera poses")
    return matrix_to_quat(T[:, :3, :3]), T[:, :3, 3].copy()


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """[M, 3] path vertices -> [M - 1, 2, 3] line segments joining consecutive ones."""
    P = _as_points("points", points)
    if len(P) < 2:
        return np.zeros((0, 2, 3))
    return np.stack([P[:-1], P[1:]], axis=1)


def gain_colors(gains: np.ndarray) -> np.ndarray:
    """[K] gains -> [K, 3] uint8 colours from dark blue (the lowest) to yellow (the highest).

    Gains are scaled to [0, 1] by their range; equal gains are all yellow.
    """
    g = np.asarray(gains, dtype=np.float64).reshape(-1)
    if not len(g):
        return np.zeros((0, 3), np.uint8)
    finite = np.isfinite(g)
    g = np.where(finite, g, g[finite].min() if finite.any() else 0.0)  # non-finite: the lowest
    span = g.max() - g.min()
    t = np.ones_like(g) if span <= 0 else (g - g.min()) / span
    low, high = np.array([40, 30, 120.0]), np.array([250, 220, 30.0])
    return np.rint(low + t[:, None] * (high - low)).astype(np.uint8)


def fruit_label_text(fruit_id: int, volume_m3: float) -> str:
    """Label of one fruit cluster, its volume in cubic centimetres (``fruit 3: 152.4 cm³``)."""
    return f"fruit {int(fruit_id)}: {float(volume_m3) * 1e6:.1f} cm³"


def subsample(n: int, limit: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``limit`` of ``n`` items (all of them when ``n <= limit``)."""
    if limit <= 0:
        raise ValidationError("limit", limit, "a positive number of items")
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))
