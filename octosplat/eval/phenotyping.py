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
3. Splitting merged fruits (``split_merged``, on by default; off gives the paper's plain DBSCAN).
   DBSCAN joins fruits that touch (tomato trusses, neighbouring peppers) into one cluster, whose
   hull then spans several fruits. Fruit points sample fruit *surfaces*, so the points of a single
   fruit lie near the surface of their convex hull, while in a merged cluster the points where two
   fruits meet lie deep inside the hull. Per cluster, without ground truth:

   a. Depth of each point below the cluster's hull (:func:`hull_depth`). A cluster whose 95th
      percentile depth is below ``split_concavity`` of its equivalent-sphere radius is one convex
      blob and is kept; so is one whose median depth exceeds ``split_max_solidity`` of it (a solid
      cloud fills its hull; it is not a sampled surface).
   b. Candidate partitions: spectral cuts of the k-nearest-neighbour graph of (at most
      ``split_sample_points`` of) its points into k = 2 up to ``split_max_parts`` parts; they cut
      the sampled surface where it is narrow. The graph takes the fewest neighbours per point (10,
      20, 40 or 80) that connect it: fruits of a truss seen from a few views are often joined by
      only a few points, which a sparse graph leaves in separate pieces. The first k is accepted
      whose parts all have at least ``min_samples`` points, a hull volume of at least
      ``split_min_part_fraction`` of the map's median cluster volume, and a blob shape (smallest
      principal spread >= ``split_min_thickness`` of the largest), and where every boundary between
      two parts (points with a k-nearest neighbour in the other part) is a concave neck: its median
      depth below the cluster's hull is at least ``split_neck_depth`` of the cluster's equivalent
      radius *and* ``split_neck_contrast`` times the thickness of either part (median depth of a
      part's points below its own hull). Cutting one fruit in pieces fails the first test (the cut
      runs along the hull surface); a solid or thick blob fails the second.
   c. Every point joins the part of its nearest sampled point, then moves to the neighbouring part
      whose least-squares sphere it lies closest to (so the boundary sits where the surfaces
      meet); each part is examined again (a truss is split step by step), up to four levels deep.

   All thresholds are relative (to radii, to the map's median cluster), so one setting serves
   peppers and tomatoes and maps of any density.
4. Fragments (off by default): clusters with fewer than ``min_cluster_points`` points, or whose
   hull volume is below ``min_volume_fraction`` of the 90th-percentile cluster volume, are
   mislabelled leaf patches rather than fruits, and their points count as noise.
5. Per cluster: centroid (mean of its points), and volume = volume of the convex hull of its
   points (scipy ``ConvexHull``). A cluster whose points are coplanar or collinear has no 3-D hull:
   its volume is 0 and it is counted in ``degenerate_hulls`` with a logged warning.
6. ``Accuracy = 1 - |gt - est| / gt``, clamped at 0 (an estimate more than twice the truth scores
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
    "hull_depth",
    "radius_outlier_mask",
    "split_cluster",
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
    split_merged: bool = Field(
        True,
        description="Split DBSCAN clusters that hold several touching fruits at their concave necks "
        "(needs no ground truth); false gives the paper's plain DBSCAN clusters.",
    )
    split_concavity: float = Field(
        0.15,
        gt=0.0,
        description="A cluster is examined for a split when the 95th percentile of its points' depth "
        "below its convex hull exceeds this fraction of its equivalent-sphere radius.",
    )
    split_max_solidity: float = Field(
        0.25,
        gt=0.0,
        description="Clusters whose median point lies deeper below the hull than this fraction of the "
        "equivalent-sphere radius fill their hull (a solid cloud, not a sampled fruit surface) and "
        "are never split.",
    )
    split_neck_depth: float = Field(
        0.15,
        gt=0.0,
        description="A split is accepted only when the points along every boundary between two parts "
        "lie this deep below the cluster's hull (median, relative to the cluster's "
        "equivalent-sphere radius): parts must meet in a concave neck, not on a convex surface.",
    )
    split_neck_contrast: float = Field(
        2.0,
        ge=1.0,
        description="A neck must also lie this many times deeper below the hull than the cluster's "
        "points do in general (median), so a solid or thick-shelled blob is not cut through its middle.",
    )
    split_max_parts: int = Field(
        6, ge=2, description="Most parts one split tries (k-means with k = 2 .. this); parts are split again."
    )
    split_min_part_fraction: float = Field(
        0.05,
        gt=0.0,
        lt=1.0,
        description="Every part of a split needs a hull volume of at least this fraction of the median "
        "cluster volume of the map (relative, like min_volume_fraction).",
    )
    split_min_thickness: float = Field(
        0.2,
        ge=0.0,
        lt=1.0,
        description="Every part of a split must be a blob: its smallest principal standard deviation at "
        "least this fraction of its largest (a flat leaf or stem patch is not a fruit).",
    )
    split_sample_points: int = Field(
        1500, ge=50, description="Points per cluster the split search works on (all points are assigned)."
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


# ----------------------------------------------------------------------------- splitting merged fruits


def hull_depth(points: np.ndarray, hull: ConvexHull) -> np.ndarray:
    """[N] distance (metres, >= 0) of each point to the surface of ``hull``, measured inwards.

    ``hull`` must be the convex hull of ``points`` (or contain them); points on the hull are 0.
    """
    # equations rows are (n, offset) with n . x + offset <= 0 inside and |n| = 1
    signed = points @ hull.equations[:, :3].T + hull.equations[:, 3]
    return np.maximum(-signed.max(axis=1), 0.0)


def _equivalent_radius(volume: float) -> float:
    """Radius (m) of the sphere of ``volume`` cubic metres."""
    return (3.0 * volume / (4.0 * math.pi)) ** (1.0 / 3.0)


@dataclass(frozen=True)
class _SplitRule:
    """The thresholds of :func:`split_cluster` (see :class:`PhenotypingConfig`)."""

    concavity: float
    max_solidity: float
    neck_depth: float
    neck_contrast: float
    max_parts: int
    min_part_volume: float
    min_thickness: float
    min_part_points: int
    sample_points: int
    max_depth: int = 4


def split_cluster(points: np.ndarray, rule: _SplitRule, depth: int = 0) -> list[np.ndarray]:
    """Split one DBSCAN cluster into the touching fruits it holds.

    Args:
        points: [N, 3] the cluster's points, metres.
        rule: the thresholds.
        depth: recursion depth (parts of an accepted split are split again).

    Returns:
        Index arrays into ``points``, one per fruit (a single array of all indices when the cluster
        is one blob or no split passes the tests).
    """
    n = len(points)
    whole = [np.arange(n)]
    if depth >= rule.max_depth or n < 2 * rule.min_part_points:
        return whole
    hull = _hull(points)
    if hull is None or hull.volume < 2.0 * rule.min_part_volume:
        return whole
    d = hull_depth(points, hull)
    radius = _equivalent_radius(hull.volume)
    if np.percentile(d, 95) < rule.concavity * radius:
        return whole  # every point near the hull surface: one convex blob
    if np.median(d) > rule.max_solidity * radius:
        return whole  # points fill the hull: a solid cloud, not a sampled surface
    rng = np.random.default_rng(0)
    sub = (
        np.sort(rng.choice(n, rule.sample_points, replace=False)) if n > rule.sample_points else np.arange(n)
    )
    best = _best_partition(points[sub], d[sub], radius, rule)
    if best is None:
        return whole
    # every point joins the part of its nearest sampled point
    _, nearest = cKDTree(points[sub]).query(points, k=1)
    labels = _refine_on_spheres(points, best[nearest])
    out: list[np.ndarray] = []
    for part in range(int(labels.max()) + 1):
        idx = np.flatnonzero(labels == part)
        out.extend(idx[sub_idx] for sub_idx in split_cluster(points[idx], rule, depth + 1))
    return out


def _refine_on_spheres(points: np.ndarray, labels: np.ndarray, rounds: int = 2) -> np.ndarray:
    """Move each point to the part whose fitted sphere it lies closest to (surface distance).

    Graph cuts land near, not exactly on, the neck; a point of a fruit's surface lies on that
    fruit's sphere, which puts the boundary where the surfaces meet. A point moves only to a part
    that one of its 8 nearest neighbours belongs to (no jumps across the cluster).
    """
    k = int(labels.max()) + 1
    _, nn = cKDTree(points).query(points, k=min(9, len(points)))
    for _ in range(rounds):
        cost = np.full((len(points), k), np.inf)
        for p in range(k):
            m = labels == p
            if m.sum() < 4:
                return labels
            # algebraic sphere fit: |x|^2 = 2 c.x + (r^2 - |c|^2)
            A = np.c_[2.0 * points[m], np.ones(int(m.sum()))]
            sol, *_ = np.linalg.lstsq(A, (points[m] ** 2).sum(axis=1), rcond=None)
            c, r2 = sol[:3], sol[3] + sol[:3] @ sol[:3]
            cost[:, p] = np.abs(np.linalg.norm(points - c, axis=1) - math.sqrt(max(r2, 0.0)))
        near = np.zeros((len(points), k), dtype=bool)
        near[np.repeat(np.arange(len(points)), nn.shape[1]), labels[nn].ravel()] = True
        new = np.where(near, cost, np.inf).argmin(axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
    return labels


def _hull(points: np.ndarray) -> ConvexHull | None:
    if len(points) < 4:
        return None
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0.0 or s[2] <= 1e-9 * s[0]:
        return None
    try:
        return ConvexHull(points)
    except QhullError:
        return None


KNN_NEIGHBOURS: tuple[int, ...] = (10, 20, 40, 80)
"""Neighbours per point of the split search's graph: the fewest of these that connect the sample.
Touching fruits seen from a few views are often joined by only a few points, which a sparse
neighbour graph leaves apart; spectral cuts need one connected graph, and then fall on exactly
those weak joins."""


def _best_partition(X: np.ndarray, d: np.ndarray, radius: float, rule: _SplitRule) -> np.ndarray | None:
    """[M] part labels of the first spectral partition (k = 2 .. max_parts) whose parts meet only
    in concave necks, or None when none does.

    The partitions cut the points' k-nearest-neighbour graph where it is narrow (spectral
    clustering: k-means on the first k eigenvectors of the normalised graph Laplacian), so the
    cuts follow the sampled surface and fall on the necks between fruits, whatever their sizes.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from sklearn.cluster import KMeans
    from sklearn.manifold import spectral_embedding

    tree = cKDTree(X)
    for k_nn in KNN_NEIGHBOURS:
        k_nn = min(k_nn, len(X) - 1)
        _, nn = tree.query(X, k=k_nn + 1)
        src = np.repeat(np.arange(len(X)), k_nn)
        dst = nn[:, 1:].ravel()
        graph = coo_matrix((np.ones(len(src)), (src, dst)), shape=(len(X), len(X))).tocsr()
        graph = ((graph + graph.T) > 0).astype(np.float64)
        if connected_components(graph, directed=False)[0] == 1:
            break
    else:
        return None  # no neighbour graph of the sample is connected
    emb = spectral_embedding(graph, n_components=rule.max_parts, drop_first=False, random_state=0)
    for k in range(2, rule.max_parts + 1):
        if len(X) < k * rule.min_part_points:
            break
        labels = KMeans(k, n_init=3, random_state=0).fit_predict(emb[:, :k])
        if _necks_are_concave(X, d, radius, labels, k, src, dst, rule):
            return labels
    return None


def _necks_are_concave(
    X: np.ndarray,
    d: np.ndarray,
    radius: float,
    labels: np.ndarray,
    k: int,
    src: np.ndarray,
    dst: np.ndarray,
    rule: _SplitRule,
) -> bool:
    """Whether every part is large enough and every boundary between two parts is a concave neck.

    Args:
        X: [M, 3] points; d: [M] their depth below the cluster's hull; radius: the cluster's
            equivalent-sphere radius; labels: [M] part of each.
        src, dst: the k-nearest-neighbour graph of ``X`` as edge lists.
    """
    shell = np.empty(k)  # how deep a part's points lie below the part's own hull (its thickness)
    for p in range(k):
        m = labels == p
        h = _hull(X[m]) if m.sum() >= rule.min_part_points else None
        if h is None or h.volume < rule.min_part_volume:
            return False
        spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(X[m].T)), 0.0))  # ascending
        if spread[0] < rule.min_thickness * spread[2]:
            return False  # a flat part: a leaf or stem patch, not a fruit
        shell[p] = float(np.median(hull_depth(X[m], h)))
    la, lb = labels[src], labels[dst]
    cross = la != lb
    lo, hi, ends = np.minimum(la, lb)[cross], np.maximum(la, lb)[cross], src[cross]
    necks = 0
    for i, j in set(zip(lo.tolist(), hi.tolist())):
        pts = np.unique(ends[(lo == i) & (hi == j)])
        if len(pts) < 3:
            continue  # parts that only graze each other
        neck = float(np.median(d[pts]))
        if neck < rule.neck_depth * radius:
            return False  # the parts meet on the cluster's surface: one blob cut in pieces
        if neck < rule.neck_contrast * max(shell[i], shell[j]):
            return False  # no deeper than the parts' own thickness: a solid blob cut through
        necks += 1
    return necks > 0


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
    if cfg.split_merged and len(order):
        cl, order = _split_merged(Pk, cl, order, cfg)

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


def _split_merged(
    P: np.ndarray, cl: np.ndarray, order: np.ndarray, cfg: PhenotypingConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Split every cluster of ``cl`` that holds several touching fruits; new labels and the new
    cluster order (largest first)."""
    volumes = [convex_hull_volume(P[cl == o])[0] for o in order]
    rule = _SplitRule(
        concavity=cfg.split_concavity,
        max_solidity=cfg.split_max_solidity,
        neck_depth=cfg.split_neck_depth,
        neck_contrast=cfg.split_neck_contrast,
        max_parts=cfg.split_max_parts,
        min_part_volume=cfg.split_min_part_fraction * float(np.median(volumes)),
        min_thickness=cfg.split_min_thickness,
        min_part_points=cfg.min_samples,
        sample_points=cfg.split_sample_points,
    )
    out = cl.copy()
    next_id = int(cl.max()) + 1
    for o in order:
        members = np.flatnonzero(cl == o)
        parts = split_cluster(P[members], rule)
        for part in parts[1:]:
            out[members[part]] = next_id
            next_id += 1
    ids, sizes = np.unique(out[out >= 0], return_counts=True)
    return out, ids[np.lexsort((ids, -sizes))]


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
