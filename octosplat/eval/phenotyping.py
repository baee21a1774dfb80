"""Phenotyping from a fruit point cloud: denoise, cluster fruits (DBSCAN), count them, measure volume.

Input is the reconstructed fruit points [N, 3] (world frame, metres); output is one row per fruit
(``fruits.csv``) and the paper's count and volume accuracies. It reads no map and renders nothing.

Steps (the paper's Phenotyping section):

1. Optional denoising (off by default): *statistical* removal drops points whose mean distance
   to their ``statistical_neighbors`` nearest neighbours exceeds the cloud-wide mean of that
   quantity by more than ``statistical_std_ratio`` standard deviations (Open3D's
   ``remove_statistical_outlier`` rule); *radius* removal drops points with fewer than
   ``radius_min_points`` other points within ``radius`` metres.
2. DBSCAN with ``eps`` (0.02 m) and ``min_samples`` (10, the point itself included, as in
   scikit-learn); DBSCAN noise is not a fruit. The paper calibrates these on row 1 and evaluates
   on rows 2 to 6.
3. Fragments (off by default): clusters with fewer than ``min_cluster_points`` points, or whose
   hull volume is below ``min_volume_fraction`` of the 90th-percentile cluster volume, are
   mislabelled leaf patches rather than fruits, and their points count as noise.
4. Per cluster: centroid (mean of its points), and volume = volume of the convex hull of its
   points (scipy ``ConvexHull``). A cluster whose points are coplanar or collinear has no 3-D hull:
   its volume is 0 and it is counted in ``degenerate_hulls`` with a logged warning.
5. ``Accuracy = 1 - |gt - est| / gt``, clamped at 0 (an estimate more than twice the truth scores
   0, not a negative number). With ``gt = 0`` the accuracy is 1 if ``est = 0`` and 0 otherwise.
   Count accuracy compares numbers of fruits; volume accuracy compares total volumes, each
   the sum over fruits.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field
from scipy.optimize import linear_sum_assignment
from scipy.spatial import ConvexHull, QhullError, cKDTree

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig
from octosplat.eval.geometry import as_points
from octosplat.io.atomic import write_csv

log = logging.getLogger(__name__)

FRUITS_CSV_FIELDS = ("id", "centroid_x", "centroid_y", "centroid_z", "volume", "num_points")
"""Columns of ``fruits.csv``: centroid in metres (world frame), volume in cubic metres."""

__all__ = [
    "FRUITS_CSV_FIELDS",
    "Fruit",
    "FruitMatch",
    "PhenotypingConfig",
    "PhenotypingResult",
    "accuracy",
    "convex_hull_volume",
    "match_fruits",
    "phenotype",
    "phenotyping_accuracy",
    "radius_outlier_mask",
    "statistical_outlier_mask",
    "write_fruits_csv",
]


class PhenotypingConfig(PluginConfig):
    """Denoising and clustering of fruit points (the paper's DBSCAN defaults)."""

    eps: float = Field(0.02, gt=0.0, description="DBSCAN neighbourhood radius in metres.")
    min_samples: int = Field(
        10, ge=1, description="DBSCAN minimum points per core neighbourhood (incl. itself)."
    )
    denoise: Literal["none", "statistical", "radius", "both"] = Field(
        "none", description="Outlier removal before clustering ('both' = statistical, then radius)."
    )
    statistical_neighbors: int = Field(20, ge=1, description="Neighbours for statistical outlier removal.")
    statistical_std_ratio: float = Field(
        2.0, gt=0.0, description="Std-dev multiplier for statistical removal."
    )
    radius: float = Field(0.04, gt=0.0, description="Radius (m) for radius outlier removal.")
    radius_min_points: int = Field(
        10, ge=1, description="Other points required within the radius to keep a point."
    )
    min_cluster_points: int = Field(
        1, ge=1, description="Clusters with fewer points are fragments, not fruits (1: keep every cluster)."
    )
    min_volume_fraction: float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="Clusters whose hull volume is below this fraction of the 90th-percentile cluster "
        "volume are fragments (mislabelled leaf patches), not fruits; 0 keeps every cluster. Relative, "
        "so one value serves fruits of any size and maps of any density.",
    )


@dataclass(frozen=True)
class Fruit:
    """One fruit cluster.

    Attributes:
        id: running index, largest cluster first.
        centroid: [3] float64 mean of its points, world frame, metres.
        volume: convex-hull volume in cubic metres (0 for a degenerate cluster).
        num_points: points in the cluster.
        degenerate: True when the points span no 3-D hull.
    """

    id: int
    centroid: np.ndarray
    volume: float
    num_points: int
    degenerate: bool = False

    def row(self) -> dict[str, float | int]:
        """The ``fruits.csv`` row."""
        x, y, z = (float(v) for v in self.centroid)
        return {
            "id": self.id,
            "centroid_x": x,
            "centroid_y": y,
            "centroid_z": z,
            "volume": self.volume,
            "num_points": self.num_points,
        }


@dataclass
class PhenotypingResult:
    """Fruits found in a point cloud and what was discarded on the way.

    Attributes:
        fruits: clusters, largest first.
        labels: [N] int64 fruit id per input point; -1 for DBSCAN noise, -2 for points removed by
            denoising, -3 for non-finite input rows.
        removed_by_denoise: points removed by outlier removal.
        noise_points: points DBSCAN left unclustered.
        nonfinite_points: input rows dropped for NaN/inf.
        degenerate_hulls: clusters whose volume is 0 because they span no 3-D hull.
    """

    fruits: list[Fruit]
    labels: np.ndarray = field(repr=False)
    removed_by_denoise: int = 0
    noise_points: int = 0
    nonfinite_points: int = 0
    degenerate_hulls: int = 0

    @property
    def count(self) -> int:
        """Number of fruits."""
        return len(self.fruits)

    @property
    def total_volume(self) -> float:
        """Sum of fruit volumes, cubic metres."""
        return float(sum(f.volume for f in self.fruits))

    def rows(self) -> list[dict[str, float | int]]:
        """Rows for ``fruits.csv`` (columns :data:`FRUITS_CSV_FIELDS`)."""
        return [f.row() for f in self.fruits]

    @property
    def centroids(self) -> np.ndarray:
        """[K, 3] fruit centroids."""
        return np.array([f.centroid for f in self.fruits]).reshape(-1, 3)


# ----------------------------------------------------------------------------- denoising


def statistical_outlier_mask(
    points: np.ndarray, nb_neighbors: int = 20, std_ratio: float = 2.0
) -> np.ndarray:
    """[N] bool, True for points kept by statistical outlier removal (see the module docstring)."""
    n = len(points)
    if n <= 1:
        return np.ones(n, dtype=bool)
    k = min(nb_neighbors, n - 1)
    d, _ = cKDTree(points).query(points, k=k + 1, workers=-1)
    mean_d = d[:, 1:].mean(axis=1)
    limit = mean_d.mean() + std_ratio * mean_d.std()
    return mean_d <= limit


def radius_outlier_mask(points: np.ndarray, radius: float = 0.04, min_points: int = 10) -> np.ndarray:
    """[N] bool, True for points with at least ``min_points`` other points within ``radius`` m."""
    if len(points) == 0:
        return np.ones(0, dtype=bool)
    counts = cKDTree(points).query_ball_point(points, r=radius, return_length=True, workers=-1)
    return (np.asarray(counts) - 1) >= min_points


# ----------------------------------------------------------------------------- volume


def convex_hull_volume(points: np.ndarray) -> tuple[float, bool]:
    """Volume of the convex hull of ``points`` [N, 3] in cubic metres.

    Returns:
        ``(volume, degenerate)``: ``(0.0, True)`` when the points are fewer than 4 or coplanar
        or collinear (no 3-D hull exists).
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 4:
        return 0.0, True
    centred = pts - pts.mean(axis=0)
    # rank test first: qhull on exactly planar input raises, near-planar input may not
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0.0 or s[2] <= 1e-9 * s[0]:
        return 0.0, True
    try:
        hull = ConvexHull(centred)
    except QhullError:
        return 0.0, True
    return float(hull.volume), False


# ----------------------------------------------------------------------------- clustering


def phenotype(points: np.ndarray, config: PhenotypingConfig | None = None) -> PhenotypingResult:
    """Cluster fruit points into fruits and measure each one.

    Args:
        points: [N, 3] reconstructed fruit points, world frame, metres.
        config: denoising and DBSCAN parameters (the paper's defaults when None).

    Returns:
        The fruits and the discard counts; an empty or all-noise cloud gives no fruits.

    Raises:
        ValidationError: when ``points`` is not [N, 3] numeric.
    """
    from sklearn.cluster import DBSCAN

    cfg = config or PhenotypingConfig()
    raw = np.asarray(points)
    P, nonfinite = as_points(raw, "points")
    n_in = 0 if raw.size == 0 else raw.shape[0]
    labels = np.full(n_in, -3, dtype=np.int64)
    finite_idx = np.flatnonzero(np.isfinite(raw).all(axis=1)) if n_in else np.zeros(0, dtype=np.int64)

    keep = np.ones(len(P), dtype=bool)
    if cfg.denoise in ("statistical", "both"):
        keep &= statistical_outlier_mask(P, cfg.statistical_neighbors, cfg.statistical_std_ratio)
    if cfg.denoise in ("radius", "both"):
        sub = np.flatnonzero(keep)
        keep[sub] = radius_outlier_mask(P[sub], cfg.radius, cfg.radius_min_points)
    removed = int(len(P) - keep.sum())
    labels[finite_idx[~keep]] = -2
    kept_idx = finite_idx[keep]
    Pk = P[keep]

    if len(Pk) == 0:
        return PhenotypingResult([], labels, removed, 0, nonfinite, 0)
    db = DBSCAN(eps=cfg.eps, min_samples=cfg.min_samples).fit(Pk)
    cl = db.labels_.astype(np.int64)
    noise = int(np.count_nonzero(cl < 0))
    ids, sizes = np.unique(cl[cl >= 0], return_counts=True)
    order = ids[np.lexsort((ids, -sizes))]  # largest first, ties by DBSCAN id

    cl, order, n = _clusters_to_noise(cl, order, ids[sizes < cfg.min_cluster_points])
    noise += n

    members = {int(old): Pk[cl == old] for old in order}
    hulls = {old: convex_hull_volume(pts) for old, pts in members.items()}
    if cfg.min_volume_fraction > 0 and len(order):
        reference = float(np.percentile([v for v, _ in hulls.values()], 90))
        fragments = [o for o in order if hulls[int(o)][0] < cfg.min_volume_fraction * reference]
        cl, order, n = _clusters_to_noise(cl, order, np.array(fragments, dtype=np.int64))
        noise += n

    fruits: list[Fruit] = []
    degenerate = 0
    relabel = np.full(int(cl.max()) + 2, -1, dtype=np.int64)
    for new_id, old in enumerate(order):
        pts = members[int(old)]
        volume, is_degenerate = hulls[int(old)]
        if is_degenerate:
            degenerate += 1
            log.warning(
                "fruit cluster %d (%d points) spans no 3-D hull; its volume counts as 0", new_id, len(pts)
            )
        fruits.append(Fruit(new_id, pts.mean(axis=0), volume, int(len(pts)), is_degenerate))
        relabel[old] = new_id
    labels[kept_idx] = np.where(cl >= 0, relabel[np.maximum(cl, 0)], -1)
    return PhenotypingResult(fruits, labels, removed, noise, nonfinite, degenerate)


def _clusters_to_noise(
    cl: np.ndarray, order: np.ndarray, drop: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Relabel the clusters ``drop`` as DBSCAN noise (-1): new labels, the remaining cluster
    order, and how many points became noise."""
    if not len(drop):
        return cl, order, 0
    hit = np.isin(cl, drop)
    return np.where(hit, -1, cl), order[~np.isin(order, drop)], int(hit.sum())


def write_fruits_csv(path: str | Path, result: PhenotypingResult) -> Path:
    """Write ``fruits.csv`` (columns :data:`FRUITS_CSV_FIELDS`) atomically; returns the path."""
    return write_csv(path, result.rows(), FRUITS_CSV_FIELDS)


# ----------------------------------------------------------------------------- accuracy


def accuracy(gt: float, est: float) -> float:
    """The paper's ``1 - |gt - est| / gt``, clamped at 0; 1 or 0 when ``gt == 0``.

    Raises:
        ValidationError: when ``gt`` or ``est`` is negative or not finite.
    """
    for name, v in (("gt", gt), ("est", est)):
        if not math.isfinite(v) or v < 0:
            raise ValidationError(f"accuracy.{name}", v, "a finite value >= 0")
    if gt == 0:
        return 1.0 if est == 0 else 0.0
    return max(0.0, 1.0 - abs(gt - est) / gt)


def phenotyping_accuracy(result: PhenotypingResult, gt_volumes: Sequence[float]) -> dict[str, float | int]:
    """Count and total-volume accuracy of ``result`` against the true fruits.

    Args:
        result: the estimate from :func:`phenotype`.
        gt_volumes: volume of each true fruit in cubic metres (its length is the true count).

    Returns:
        ``count_accuracy``, ``volume_accuracy``, ``gt_count``, ``est_count``,
        ``gt_total_volume``, ``est_total_volume`` (m^3).
    """
    gt_v = np.asarray(gt_volumes, dtype=np.float64).reshape(-1)
    gt_total = float(gt_v.sum())
    return {
        "count_accuracy": accuracy(float(len(gt_v)), float(result.count)),
        "volume_accuracy": accuracy(gt_total, result.total_volume),
        "gt_count": int(len(gt_v)),
        "est_count": result.count,
        "gt_total_volume": gt_total,
        "est_total_volume": result.total_volume,
    }


@dataclass(frozen=True)
class FruitMatch:
    """A one-to-one pairing of estimated and true fruits by centroid distance.

    Attributes:
        pairs: [M, 2] int64 (estimated index, true index).
        distances: [M] float64 centroid distances in metres.
        unmatched_est: estimated indices without a partner (spurious or merged fruits).
        unmatched_gt: true indices without a partner (missed fruits).
    """

    pairs: np.ndarray
    distances: np.ndarray
    unmatched_est: list[int]
    unmatched_gt: list[int]


def match_fruits(
    est_centroids: np.ndarray, gt_centroids: np.ndarray, max_distance: float = 0.05
) -> FruitMatch:
    """Pair estimated and true fruits minimising total centroid distance (Hungarian assignment).

    Pairs farther apart than ``max_distance`` metres are not matches.
    """
    E, _ = as_points(est_centroids, "est_centroids")
    G, _ = as_points(gt_centroids, "gt_centroids")
    if len(E) == 0 or len(G) == 0:
        return FruitMatch(np.zeros((0, 2), np.int64), np.zeros(0), list(range(len(E))), list(range(len(G))))
    d = np.linalg.norm(E[:, None] - G[None], axis=-1)
    cost = np.where(d <= max_distance, d, 1e6)
    r, c = linear_sum_assignment(cost)
    ok = d[r, c] <= max_distance
    r, c = r[ok], c[ok]
    return FruitMatch(
        np.stack([r, c], axis=1).astype(np.int64),
        d[r, c],
        sorted(set(range(len(E))) - set(r.tolist())),
        sorted(set(range(len(G))) - set(c.tolist())),
    )
