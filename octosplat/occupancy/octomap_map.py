"""The ``octomap`` occupancy map: the real C++ OctoMap (pyoctomap) with a semantic layer beside it.

The reference and baseline for :mod:`octosplat.occupancy.semantic_voxels`. Occupancy comes from
OctoMap's own ``insertPointCloud`` (discretised rays, hit/miss model, clamping); pyoctomap has no
multi-class tree, so class log-odds of hit voxels live in sorted numpy arrays keyed by voxel key
and are updated with the same psi/phi rule. Read-outs (states, class distributions, leaves, ray
casts) go through :mod:`octosplat.occupancy.octree_access`: compiled kernels that read OctoMap's
nodes in place (pyoctomap binds neither computeRayKeys nor a batched search), fast enough for a
whole active loop at 0.01 m, or their pyoctomap-API twins (``kernel: reference``, slow, for tests
and comparisons).
"""

from __future__ import annotations

import logging
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    BuildContext,
    IntegrationStats,
    OccupancyMap,
    PluginConfig,
    RayRuns,
)
from octosplat.core.types import NUM_CLASSES, Frame
from octosplat.occupancy.collision import check_points, segments_touch, spheres_touch
from octosplat.occupancy.frontiers import cluster_centroids, frontier_mask
from octosplat.occupancy.inputs import check_rays, check_semantics
from octosplat.occupancy.octree_access import (
    TREE_HALF_KEYS,
    class_distribution,
    get_octree_access,
    occupancy_probability,
    pack_keys,
    states_of,
)
from octosplat.occupancy.semantic_voxels import SemanticVoxelConfig
from octosplat.occupancy.sensor_model import logit

log = logging.getLogger(__name__)

FAR_KEY = 1 << 19
"""Key given to non-finite points: outside OctoMap's range, inside the semantic layer's packing."""


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


def discrete_end_points(points: np.ndarray, resolution: float) -> np.ndarray:
    """Centres [M, 3] of the voxels OctoMap puts points [N, 3] in (float32 coordinates, as
    pyoctomap hands them over), each voxel once, in key order; OctoMap's computeDiscreteUpdate."""
    p = np.asarray(points, dtype=np.float32).astype(np.float64)
    keys = np.floor(p * (1.0 / resolution)).astype(np.int64)
    ok = np.all((keys >= -TREE_HALF_KEYS) & (keys < TREE_HALF_KEYS), axis=1)
    packed = np.unique(pack_keys(keys[ok]))
    mask = (1 << 21) - 1
    k = np.stack([(packed >> 42) & mask, (packed >> 21) & mask, packed & mask], axis=1) - (1 << 20)
    return np.ascontiguousarray((k + 0.5) * resolution)


def merge_semantic_hits(
    keys: np.ndarray,
    h: np.ndarray,
    hit_keys: np.ndarray,
    inc: np.ndarray,
    init: float,
    l_min: float,
    l_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Add increments ``inc`` [U, C] to the class log-odds of unique sorted packed ``hit_keys`` [U]
    in the semantic layer (sorted packed ``keys`` [S], ``h`` [S, C] float32), new voxels starting at
    ``init``; clamped to [l_min, l_max]. Returns new arrays (keys, h), the inputs untouched; new
    rows go in at their sorted place (O(S + U log S)). Twin of :func:`merge_semantic_hits_reference`."""
    pos = np.searchsorted(keys, hit_keys)
    found = pos < len(keys)
    found[found] = keys[pos[found]] == hit_keys[found]
    new = hit_keys[~found]
    if len(new):
        at = np.searchsorted(keys, new)
        keys = np.insert(keys, at, new)
        h = np.insert(h, at, np.float32(init), axis=0)
    rows = np.searchsorted(keys, hit_keys)
    h = h if len(new) else h.copy()
    h[rows] = np.clip(h[rows] + inc, l_min, l_max)
    return keys, h


def merge_semantic_hits_reference(
    keys: np.ndarray,
    h: np.ndarray,
    hit_keys: np.ndarray,
    inc: np.ndarray,
    init: float,
    l_min: float,
    l_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`merge_semantic_hits` by re-sorting the union of old and hit keys."""
    merged = np.union1d(keys, hit_keys)
    out = np.full((len(merged), h.shape[1]), init, dtype=np.float32)
    out[np.searchsorted(merged, keys)] = h
    rows = np.searchsorted(merged, hit_keys)
    out[rows] = np.clip(out[rows] + inc, l_min, l_max)
    return merged, out


class OctoMapConfig(PluginConfig):
    """Config of :class:`OctoMapOccupancy`; sensor-model defaults are OctoMap's own."""

    type: Literal["octomap"] = "octomap"
    resolution: float = Field(0.05, ge=1e-3, le=10.0, description="Leaf size in metres.")
    max_range: float = Field(
        1.0, gt=0, description="insertPointCloud max range in metres (-1 in OctoMap: none)."
    )
    prob_hit: float = Field(0.7, gt=0.5, lt=1, description="OctoMap hit probability.")
    prob_miss: float = Field(0.4, gt=0, lt=0.5, description="OctoMap miss probability.")
    clamp_min: float = Field(
        0.1192, gt=0, lt=0.5, description="OctoMap lower clamping threshold (probability)."
    )
    clamp_max: float = Field(
        0.971, gt=0.5, lt=1, description="OctoMap upper clamping threshold (probability)."
    )
    occupancy_threshold: float = Field(
        0.5, gt=0, lt=1, description="OctoMap occupancy threshold (probability)."
    )
    discretize: bool = Field(
        True, description="Deduplicate end points by voxel before ray casting (OctoMap's)."
    )
    psi: float = Field(1.0, description="Semantic layer: log-odds added to the observed class on a hit.")
    phi: float = Field(-0.1, description="Semantic layer: log-odds added to the other classes on a hit.")
    class_clamp_min: float = Field(1e-4, gt=0, lt=0.5, description="Semantic layer: lower clamp per class.")
    class_clamp_max: float = Field(0.9999, gt=0.5, lt=1, description="Semantic layer: upper clamp per class.")
    frontier_cluster_size: float = Field(0.2, gt=0, description="Cell edge (m) grouping frontier voxels.")
    frontier_min_voxels: int = Field(3, ge=1, description="Frontier clusters with fewer voxels are dropped.")
    kernel: Literal["native", "reference"] = Field(
        "native",
        description="native: compiled read-outs of OctoMap's nodes; reference: pyoctomap's Python API.",
    )
    num_threads: int = Field(0, ge=0, description="OpenMP threads of the compiled read-outs (0: all cores).")

    @classmethod
    def matched_to(cls, semantic: SemanticVoxelConfig, num_classes: int = NUM_CLASSES) -> OctoMapConfig:
        """OctoMap settings whose binary states follow a semantic voxel map's as closely as possible.

        A first hit raises a fresh semantic voxel's occupancy log-odds by
        ``log((e^psi + (C - 1) e^phi) / C)`` and a pass lowers it by ``phi``; the occupancy clamps are
        the class clamps plus ``log C``. These become OctoMap's hit, miss and clamping thresholds.
        """
        model = semantic.sensor_model(num_classes)
        return cls(
            resolution=semantic.resolution,
            max_range=semantic.max_range,
            prob_hit=_sigmoid(model.unlabelled_hit),
            prob_miss=_sigmoid(model.phi),
            clamp_min=_sigmoid(model.l_min + np.log(num_classes)),
            clamp_max=_sigmoid(model.l_max + np.log(num_classes)),
            occupancy_threshold=semantic.occupancy_threshold,
            psi=semantic.psi,
            phi=semantic.phi,
            class_clamp_min=semantic.clamp_min,
            class_clamp_max=semantic.clamp_max,
            frontier_cluster_size=semantic.frontier_cluster_size,
            frontier_min_voxels=semantic.frontier_min_voxels,
        )


class OctoMapOccupancy(OccupancyMap):
    """OctoMap occupancy (pyoctomap ``OcTree``) plus per-voxel class log-odds of hit voxels.

    Attributes:
        tree: the pyoctomap ``OcTree``.
        resolution: leaf size, metres.
    """

    name: ClassVar[str] = "octomap"
    Config: ClassVar[type[PluginConfig]] = OctoMapConfig

    def __init__(self, config: OctoMapConfig | None = None, context: BuildContext | None = None) -> None:
        super().__init__(config or OctoMapConfig(), context)
        import pyoctomap

        self._pyoctomap = pyoctomap
        self.resolution = float(self.config.resolution)
        self.num_classes = NUM_CLASSES
        self._lock = threading.RLock()
        self.tree = self._new_tree()
        self._sem_keys = np.zeros(0, dtype=np.int64)
        self._sem_h = np.zeros((0, self.num_classes), dtype=np.float32)
        self._l_min, self._l_max = logit(self.config.class_clamp_min), logit(self.config.class_clamp_max)
        self.access = get_octree_access(self.config.kernel, self.config.num_threads)
        self._occupied_log = float(self.tree.getOccupancyThresLog())
        self._version = 0  # bumped whenever the tree changes; keys the leaf cache
        self._undo: tuple[bytes, np.ndarray, np.ndarray] | None = None
        self._leaf_cache: tuple[int, np.ndarray, np.ndarray] | None = None

    def _new_tree(self) -> Any:
        return self._configure(self._pyoctomap.OcTree(self.resolution))

    def _configure(self, tree: Any) -> Any:
        """``tree`` with this config's sensor model (OctoMap's files do not store it)."""
        cfg = self.config
        tree.setProbHit(cfg.prob_hit)
        tree.setProbMiss(cfg.prob_miss)
        tree.setClampingThresMin(cfg.clamp_min)
        tree.setClampingThresMax(cfg.clamp_max)
        tree.setOccupancyThres(cfg.occupancy_threshold)
        return tree

    # ------------------------------------------------------------------------------ integration
    def integrate(self, frame: Frame) -> IntegrationStats:
        """Insert one frame: back-project valid pixels and call OctoMap's insertPointCloud."""
        mask = frame.valid_depth_mask()
        labels = None if frame.labels is None else frame.labels[mask]
        conf = None if frame.confidence is None else frame.confidence[mask]
        stats = self.integrate_points(frame.backproject(mask), frame.camera_center, labels, conf)
        stats.rejected_depth += int(mask.size - mask.sum())
        return stats

    def integrate_points(
        self,
        points: np.ndarray,
        origin: np.ndarray,
        labels: np.ndarray | None = None,
        confidence: np.ndarray | None = None,
    ) -> IntegrationStats:
        """Insert world points [N, 3] seen from ``origin`` [3]; non-finite rows are ignored and counted."""
        t0 = time.perf_counter()
        pts = check_points(points, "points")
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValidationError("origin", o.tolist(), "a finite [3] sensor position in metres")
        labels, confidence = check_semantics(labels, confidence, (len(pts),), self.num_classes)
        finite = np.isfinite(pts).all(axis=1)
        limit = (TREE_HALF_KEYS - 1) * self.resolution
        inside = finite & (np.abs(pts) < limit).all(axis=1)
        dist = np.linalg.norm(pts - o, axis=1)
        stats = IntegrationStats(
            points=int(finite.sum()),
            rejected_depth=int((~finite).sum()),
            out_of_range=int((finite & (dist > self.config.max_range)).sum()),
            clipped=int((finite & ~inside).sum()),
        )
        with self._lock:
            sel = np.ascontiguousarray(pts[inside])
            if len(sel):
                self._insert(sel, o)
            if labels is not None:
                hit = inside & (dist <= self.config.max_range)
                w = None if confidence is None else confidence[hit]
                self._update_semantics(self._keys(pts[hit]), labels[hit], w)
            self._version += 1
        stats.seconds = time.perf_counter() - t0
        return stats

    def _insert(self, points: np.ndarray, origin: np.ndarray) -> None:
        """OctoMap's insertPointCloud of representable points [N, 3] from ``origin`` [3].

        With ``discretize``, the native path reduces the end points to their voxel centres in numpy
        and hands those to OctoMap undiscretised: OctoMap's computeDiscreteUpdate does exactly this
        reduction before computeUpdate, and pyoctomap's own (a Python loop) is skipped. The
        reference lets pyoctomap and OctoMap discretise.
        """
        cfg = self.config
        discretize = cfg.discretize
        if discretize and self.access.name == "native":
            points, discretize = discrete_end_points(points, self.resolution), False
        self.tree.insertPointCloud(points, origin, max_range=float(cfg.max_range), discretize=discretize)

    def _keys(self, points: np.ndarray) -> np.ndarray:
        return np.floor(points / self.resolution).astype(np.int64)

    def _update_semantics(self, keys: np.ndarray, labels: np.ndarray, weights: np.ndarray | None) -> None:
        """Each hit voxel's majority label gets psi, its other classes phi (clamped)."""
        if len(keys) == 0:
            return
        uniq, inv = np.unique(pack_keys(keys), return_inverse=True)
        votes = np.zeros((len(uniq), self.num_classes))
        np.add.at(votes, (inv.reshape(-1), labels), 1.0 if weights is None else weights)
        inc = np.full((len(uniq), self.num_classes), self.config.phi, dtype=np.float32)
        inc[np.arange(len(uniq)), np.argmax(votes, axis=1)] = self.config.psi
        merge = merge_semantic_hits if self.access.name == "native" else merge_semantic_hits_reference
        self._sem_keys, self._sem_h = merge(
            self._sem_keys, self._sem_h, uniq, inc, float(-np.log(self.num_classes)), self._l_min, self._l_max
        )

    # ------------------------------------------------------------------------------ read-outs
    def point_keys(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] int64 keys ``floor(p / resolution)`` of points [N, 3] (non-finite: far outside)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) / self.resolution
        p = np.where(np.isfinite(p), p, FAR_KEY)
        return np.floor(np.clip(p, -FAR_KEY, FAR_KEY)).astype(np.int64)

    def logodds_of_keys(self, keys: np.ndarray) -> np.ndarray:
        """[N] float32 OctoMap log-odds of voxel keys [N, 3], NaN where the tree holds no node."""
        with self._lock:
            return self.access.logodds(self.tree, np.asarray(keys, dtype=np.int64).reshape(-1, 3))

    def state(self, points: np.ndarray) -> np.ndarray:
        """[N] int8 UNKNOWN / FREE / OCCUPIED as OctoMap's isNodeOccupied (unrepresentable: UNKNOWN)."""
        return self.state_of_keys(self.point_keys(check_points(points, "points")))

    def state_of_keys(self, keys: np.ndarray) -> np.ndarray:
        """[N] int8 state of voxel keys [N, 3] (keys as ``floor(p / resolution)``)."""
        return states_of(self.logodds_of_keys(keys), self._occupied_log)

    def occupancy_probability(self, points: np.ndarray) -> np.ndarray:
        """[N] float64 OctoMap occupancy probability (0.5 where unknown)."""
        keys = self.point_keys(check_points(points, "points"))
        return occupancy_probability(self.logodds_of_keys(keys))

    def class_probs(self, points: np.ndarray) -> np.ndarray:
        """[N, 1 + C]: ``[1 - p_occ, p_occ * softmax(h)]``, h the semantic layer (uniform if never hit)."""
        keys = self.point_keys(check_points(points, "points"))
        with self._lock:
            values = self.access.logodds(self.tree, keys)
            return class_distribution(keys, values, self._sem_keys, self._sem_h)

    def leaves(self) -> tuple[np.ndarray, np.ndarray]:
        """All known voxels, pruned leaves expanded: centres [N, 3] and log-odds [N] float64.

        Computed once per map version (the planner asks several times between two frames);
        callers get copies.
        """
        with self._lock:
            cache = self._leaf_cache
            if cache is None or cache[0] != self._version:
                keys, values = self.access.leaves(self.tree, self.resolution)
                cache = (self._version, (keys + 0.5) * self.resolution, values.astype(np.float64))
                self._leaf_cache = cache
        return cache[1].copy(), cache[2].copy()

    def _centres(self) -> tuple[np.ndarray, np.ndarray]:
        centres, values = self.leaves()
        occupied = states_of(values, self._occupied_log) == OCCUPIED
        return centres[occupied], centres[~occupied]

    def occupied_points(self, label: int | None = None) -> np.ndarray:
        """[N, 3] occupied voxel centres, optionally those whose likeliest class is ``label``."""
        occ, _ = self._centres()
        if label is None or len(occ) == 0:
            return occ
        packed = pack_keys(self._keys(occ))
        pos = np.clip(np.searchsorted(self._sem_keys, packed), 0, max(len(self._sem_keys) - 1, 0))
        found = (self._sem_keys[pos] == packed) if len(self._sem_keys) else np.zeros(len(occ), bool)
        keep = np.zeros(len(occ), dtype=bool)
        keep[found] = np.argmax(self._sem_h[pos[found]], axis=1) == int(label)
        return occ[keep]

    def frontier_voxels(self) -> np.ndarray:
        """[F, 3] centres of FREE voxels with OCCUPIED and UNKNOWN voxels among the 26 neighbours."""
        occ, free = self._centres()
        if len(free) == 0:
            return np.zeros((0, 3))
        ko, kf = self._keys(occ), self._keys(free)
        lo = np.minimum(ko.min(axis=0) if len(ko) else kf.min(axis=0), kf.min(axis=0)) - 1
        hi = np.maximum(ko.max(axis=0) if len(ko) else kf.max(axis=0), kf.max(axis=0)) + 2
        states = np.full(tuple(hi - lo), UNKNOWN, dtype=np.int8)
        states[tuple((kf - lo).T)] = FREE
        states[tuple((ko - lo).T)] = OCCUPIED
        return (np.argwhere(frontier_mask(states)) + lo + 0.5) * self.resolution

    def frontiers(self) -> np.ndarray:
        """[M, 3] frontier centroids (voxel-grid clustering of :meth:`frontier_voxels`)."""
        cfg = self.config
        return cluster_centroids(self.frontier_voxels(), cfg.frontier_cluster_size, cfg.frontier_min_voxels)

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float | np.ndarray) -> RayRuns:
        """Voxels along each ray up to its first occupied voxel (included) or ``max_range`` m.

        Args:
            origins: [R, 3] ray origins, metres (world).
            directions: [R, 3] directions (normalised here; zero or non-finite is an error).
            max_range: a range in metres, or one per ray [R].

        Returns:
            :class:`RayRuns`, voxels ordered from the origin outwards; unknown voxels have
            ``p_occ`` 0.5 and classes from the semantic layer (uniform where never hit).
        """
        o, d, t = check_rays(origins, directions, max_range)
        inv = 1.0 / self.resolution
        with self._lock:
            offsets, centres, state, p_occ, probs = self.access.cast(
                self.tree,
                o * inv,
                d,
                t * inv,
                self._occupied_log,
                self._sem_keys,
                self._sem_h,
                self.resolution,
            )
        return RayRuns(offsets, centres, state, p_occ, probs)

    def collides(self, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """[N] bool: a sphere of ``radius`` m at each point overlaps occupied or unknown space."""
        return spheres_touch(self.state_of_keys, points, radius, self.resolution)

    def segment_collides(self, start: np.ndarray, end: np.ndarray, radius: float = 0.0) -> bool:
        """Whether the sphere swept from ``start`` to ``end`` touches occupied or unknown space."""
        return bool(
            segments_touch(
                self.state_of_keys, np.asarray(start)[None], np.asarray(end)[None], radius, self.resolution
            )[0]
        )

    # ------------------------------------------------------------------------------ undoable updates
    def begin_update(self) -> None:
        """Start an undoable update: OctoMap's own serialisation of the tree (every node's log-odds,
        written in C++) and the semantic layer's arrays, which updates replace instead of editing."""
        with self._lock:
            self._undo = (self.tree.write(), self._sem_keys, self._sem_h)

    def commit_update(self) -> None:
        """Keep the update; drop the saved tree."""
        with self._lock:
            self._undo = None

    def rollback_update(self) -> None:
        """Put the map back as :meth:`begin_update` found it (the tree read back from its copy).

        Raises:
            RuntimeError: when no update was begun.
        """
        with self._lock:
            if self._undo is None:
                raise RuntimeError("OctoMapOccupancy.rollback_update without begin_update")
            data, self._sem_keys, self._sem_h = self._undo
            self._undo = None
            with tempfile.TemporaryDirectory(prefix="octosplat_octree_") as tmp:
                path = Path(tmp) / "tree.ot"  # pyoctomap 1.2.2 reads .ot data from files only
                path.write_bytes(data)
                tree = self.tree.read(str(path))
            if tree is None:
                raise RuntimeError(
                    f"OctoMap could not read back the tree saved by begin_update ({len(data)} bytes)"
                )
            self.tree = self._configure(tree)
            self._version += 1

    def nonfinite_fields(self) -> list[str]:
        """``["semantic_logodds"]`` when a class log-odds is NaN or inf, else ``[]`` (OctoMap clamps
        the tree's own values)."""
        with self._lock:
            return [] if bool(np.isfinite(self._sem_h).all()) else ["semantic_logodds"]

    # ------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Leaf voxels (pruned leaves expanded) with their log-odds, and the semantic layer."""
        centres, values = self.leaves()
        return {
            "config": self.config.model_dump(mode="json"),
            "centres": centres,
            "logodds": values,
            "semantic_keys": self._sem_keys.copy(),
            "semantic_logodds": self._sem_h.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Rebuild the tree leaf by leaf from :meth:`state_dict`."""
        saved = state.get("config", {})
        if float(saved.get("resolution", self.resolution)) != self.resolution:
            raise ValidationError("state.config.resolution", saved.get("resolution"), f"{self.resolution}")
        tree = self._new_tree()
        for c, v in zip(np.asarray(state["centres"]), np.asarray(state["logodds"])):
            tree.updateNode(c, float(v), True)
        tree.updateInnerOccupancy()
        with self._lock:
            self.tree = tree
            self._version += 1
            self._sem_keys = np.asarray(state["semantic_keys"], dtype=np.int64).copy()
            self._sem_h = np.asarray(state["semantic_logodds"], dtype=np.float32).copy()
