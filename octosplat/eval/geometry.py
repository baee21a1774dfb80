"""Fruit reconstruction accuracy: Chamfer distance, precision, recall and F1 between point clouds.

Compares reconstructed fruit points P (Gaussian centres or voxel centres of the fruit class) with
ground-truth fruit surface points Q, both [N, 3] in world coordinates (metres). Pure numpy/scipy.

Definitions (the paper's Metrics paragraph), with ``d(x, Y) = min_{y in Y} |x - y|_2``:

* ``CD(P, Q) = mean_{p in P} d(p, Q) + mean_{q in Q} d(q, P)``: the **sum** of the two directed
  mean nearest-neighbour distances (not their average, and not squared distances), in metres.
* ``precision = |{p in P : d(p, Q) < tau}| / |P|`` (strictly below the threshold);
  ``recall = |{q in Q : d(q, P) < tau}| / |Q|``; ``F1 = 2 P R / (P + R)`` (0 when P + R = 0).
  ``tau`` = 0.01 m, the resolution of the Semantic OctoMap baseline.

Empty clouds never raise and never give NaN: when P or Q is empty (after dropping rows with
NaN/inf, which are counted), CD and both directed means are ``inf`` and precision, recall and F1
are 0: an empty reconstruction, or a reconstruction of a scene without fruit, scores worst.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from octosplat.core.errors import ValidationError

DEFAULT_THRESHOLD = 0.01
"""Precision/recall distance threshold tau in metres (the paper's 0.01 m)."""

__all__ = [
    "DEFAULT_THRESHOLD",
    "ReconstructionMetrics",
    "as_points",
    "chamfer_distance",
    "nearest_distances",
    "precision_recall_f1",
    "reconstruction_metrics",
]


def as_points(points: np.ndarray, name: str = "points") -> tuple[np.ndarray, int]:
    """Validate a point cloud and drop non-finite rows.

    Args:
        points: [N, 3] array-like of coordinates in metres (an empty list or [0] array is an
            empty cloud).
        name: field name used in error messages.

    Returns:
        ``(points [M, 3] float64, dropped)``: the finite rows and how many rows were dropped.

    Raises:
        ValidationError: when the array is not [N, 3] or not numeric.
    """
    arr = np.asarray(points)
    if arr.size == 0:
        return np.zeros((0, 3), dtype=np.float64), 0
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValidationError(name, f"shape {arr.shape}", "[N, 3] points")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValidationError(name, f"dtype {arr.dtype}", "a numeric array")
    arr = arr.astype(np.float64, copy=False)
    finite = np.isfinite(arr).all(axis=1)
    dropped = int(arr.shape[0] - finite.sum())
    if dropped:
        arr = arr[finite]
    return arr, dropped


def nearest_distances(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Distance from each point of ``src`` [N, 3] to its nearest neighbour in ``dst`` [M, 3].

    Returns:
        [N] float64 metres; all ``inf`` when ``dst`` is empty.
    """
    src, _ = as_points(src, "src")
    dst, _ = as_points(dst, "dst")
    if len(src) == 0:
        return np.zeros(0, dtype=np.float64)
    if len(dst) == 0:
        return np.full(len(src), np.inf)
    d, _ = cKDTree(dst).query(src, k=1, workers=-1)
    return np.asarray(d, dtype=np.float64)


@dataclass(frozen=True)
class ReconstructionMetrics:
    """Point-cloud accuracy of a fruit reconstruction.

    Attributes:
        chamfer: CD in metres (sum of the two directed means); ``inf`` if a cloud is empty.
        mean_pred_to_gt: mean over reconstructed points of the distance to the ground truth, m.
        mean_gt_to_pred: mean over ground-truth points of the distance to the reconstruction, m.
        precision: fraction of reconstructed points closer than ``threshold`` to the ground truth.
        recall: fraction of ground-truth points closer than ``threshold`` to the reconstruction.
        f1: harmonic mean of precision and recall.
        threshold: tau in metres.
        num_pred: reconstructed points used (after dropping non-finite rows).
        num_gt: ground-truth points used.
        dropped_pred: reconstructed rows dropped for NaN/inf.
        dropped_gt: ground-truth rows dropped for NaN/inf.
    """

    chamfer: float
    mean_pred_to_gt: float
    mean_gt_to_pred: float
    precision: float
    recall: float
    f1: float
    threshold: float
    num_pred: int
    num_gt: int
    dropped_pred: int = 0
    dropped_gt: int = 0

    def as_dict(self) -> dict[str, float | int | None]:
        """Plain values; ``inf`` becomes ``None`` (strict JSON)."""
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()
        }


def _f1(p: float, r: float) -> float:
    return 0.0 if p + r <= 0.0 else 2.0 * p * r / (p + r)


def reconstruction_metrics(
    pred: np.ndarray, gt: np.ndarray, threshold: float = DEFAULT_THRESHOLD
) -> ReconstructionMetrics:
    """Chamfer distance, precision, recall and F1 of ``pred`` [N, 3] against ``gt`` [M, 3].

    Args:
        pred: reconstructed fruit points, world frame, metres.
        gt: ground-truth fruit surface points, same frame.
        threshold: tau in metres (> 0).

    Returns:
        The metrics; worst values (see the module docstring) when a cloud is empty.

    Raises:
        ValidationError: on malformed clouds or a threshold that is not a positive number.
    """
    if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold > 0):
        raise ValidationError("threshold", threshold, "a finite distance > 0 in metres")
    P, dropped_p = as_points(pred, "pred")
    Q, dropped_q = as_points(gt, "gt")
    if len(P) == 0 or len(Q) == 0:
        return ReconstructionMetrics(
            math.inf,
            math.inf,
            math.inf,
            0.0,
            0.0,
            0.0,
            float(threshold),
            len(P),
            len(Q),
            dropped_p,
            dropped_q,
        )
    d_pq = nearest_distances(P, Q)
    d_qp = nearest_distances(Q, P)
    mean_pq = float(d_pq.mean())
    mean_qp = float(d_qp.mean())
    precision = float(np.count_nonzero(d_pq < threshold)) / len(P)
    recall = float(np.count_nonzero(d_qp < threshold)) / len(Q)
    return ReconstructionMetrics(
        chamfer=mean_pq + mean_qp,
        mean_pred_to_gt=mean_pq,
        mean_gt_to_pred=mean_qp,
        precision=precision,
        recall=recall,
        f1=_f1(precision, recall),
        threshold=float(threshold),
        num_pred=len(P),
        num_gt=len(Q),
        dropped_pred=dropped_p,
        dropped_gt=dropped_q,
    )


def chamfer_distance(pred: np.ndarray, gt: np.ndarray) -> float:
    """CD in metres (sum of both directed mean nearest-neighbour distances); ``inf`` if empty."""
    return reconstruction_metrics(pred, gt).chamfer


def precision_recall_f1(
    pred: np.ndarray, gt: np.ndarray, threshold: float = DEFAULT_THRESHOLD
) -> tuple[float, float, float]:
    """``(precision, recall, f1)`` at ``threshold`` metres; zeros when a cloud is empty."""
    m = reconstruction_metrics(pred, gt, threshold)
    return m.precision, m.recall, m.f1
