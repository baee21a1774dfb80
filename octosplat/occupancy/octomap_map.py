"""The ``octomap`` occupancy map: the real C++ OctoMap (pyoctomap) with a semantic layer beside it.

The reference and baseline for :mod:`octosplat.occupancy.semantic_voxels`. Occupancy comes from
OctoMap's own ``insertPointCloud`` (discretised rays, hit/miss model, clamping); pyoctomap has no
multi-class tree, so class log-odds of hit voxels live in sorted numpy arrays keyed by voxel key
and are updated with the same psi/phi rule. Ray walks are our own (pyoctomap binds no
computeRayKeys); they are slow Python and meant for tests and comparisons, not for planning.
"""

from __future__ import annotations

import logging
import threading
import time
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
from octosplat.occupancy.reference import ray_walk
from octosplat.occupancy.semantic_voxels import SemanticVoxelConfig
from octosplat.occupancy.sensor_model import categorical, logit

log = logging.getLogger(__name__)

TREE_HALF_KEYS = 32768
"""OctoMap's key offset: coordinates within +-32768 voxels are representable."""


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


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

    def _new_tree(self) -> Any:
        cfg = self.config
        tree = self._pyoctomap.OcTree(self.resolution)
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
                self.tree.insertPointCloud(
                    sel, o, max_range=float(self.config.max_range), discretize=self.config.discretize
                )
            if labels is not None:
                hit = inside & (dist <= self.config.max_range)
                w = None if confidence is None else confidence[hit]
                self._update_semantics(self._keys(pts[hit]), labels[hit], w)
        stats.seconds = time.perf_counter() - t0
        return stats

    def _keys(self, points: np.ndarray) -> np.ndarray:
        return np.floor(points / self.resolution).astype(np.int64)

    @staticmethod
    def _pack(keys: np.ndarray) -> np.ndarray:
        k = keys + (1 << 20)
        return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]

    def _update_semantics(self, keys: np.ndarray, labels: np.ndarray, weights: np.ndarray | None) -> None:
        if len(keys) == 0:
            return
        packed = self._pack(keys)
        uniq, inv = np.unique(packed, return_inverse=True)
        votes = np.zeros((len(uniq), self.num_classes))
        np.add.at(votes, (inv.reshape(-1), labels), 1.0 if weights is None else weights)
        cls = np.argmax(votes, axis=1)
        merged = np.union1d(self._sem_keys, uniq)
        h = np.full((len(merged), self.num_classes), -np.log(self.num_classes), dtype=np.float32)
        h[np.searchsorted(merged, self._sem_keys)] = self._sem_h
        rows = np.searchsorted(merged, uniq)
        inc = np.full((len(uniq), self.num_classes), self.config.phi, dtype=np.float32)
        inc[np.arange(len(uniq)), cls] = self.config.psi
        h[rows] = np.clip(h[rows] + inc, self._l_min, self._l_max)
        self._sem_keys, self._sem_h = merged, h

    # ------------------------------------------------------------------------------ read-outs
    def _representable(self, points: np.ndarray) -> np.ndarray:
        limit = (TREE_HALF_KEYS - 1) * self.resolution
        return np.isfinite(points).all(axis=1) & (np.abs(points) < limit).all(axis=1)

    def state(self, points: np.ndarray) -> np.ndarray:
        """[N] int8 UNKNOWN / FREE / OCCUPIED from OctoMap's getLabels (unrepresentable: UNKNOWN)."""
        pts = check_points(points, "points")
        out = np.full(len(pts), UNKNOWN, dtype=np.int8)
        ok = self._representable(pts)
        if ok.any():
            with self._lock:
                out[ok] = self.tree.getLabels(np.ascontiguousarray(pts[ok])).astype(np.int8)
        return out

    def state_of_keys(self, keys: np.ndarray) -> np.ndarray:
        """[N] int8 state of voxel keys [N, 3] (keys as ``floor(p / resolution)``)."""
        return self.state((np.asarray(keys, dtype=np.float64).reshape(-1, 3) + 0.5) * self.resolution)

    def occupancy_probability(self, points: np.ndarray) -> np.ndarray:
        """[N] float64 OctoMap occupancy probability (0.5 where unknown)."""
        pts = check_points(points, "points")
        out = np.full(len(pts), 0.5)
        ok = np.flatnonzero(self._representable(pts))
        with self._lock:
            for i in ok:
                node = self.tree.search(pts[i])
                if node is not None:
                    out[i] = node.getOccupancy()
        return out

    def class_probs(self, points: np.ndarray) -> np.ndarray:
        """[N, 1 + C]: ``[1 - p_occ, p_occ * softmax(h)]``, h the semantic layer (uniform if never hit)."""
        pts = check_points(points, "points")
        p = self.occupancy_probability(pts)
        q = np.full((len(pts), self.num_classes), 1.0 / self.num_classes)
        if len(self._sem_keys) and len(pts):
            packed = self._pack(self._keys(np.where(np.isfinite(pts), pts, 0.0)))
            pos = np.clip(np.searchsorted(self._sem_keys, packed), 0, len(self._sem_keys) - 1)
            found = self._sem_keys[pos] == packed
            q[found] = categorical(self._sem_h[pos[found]])[:, 1:]
            q[found] /= q[found].sum(axis=1, keepdims=True)
        return np.concatenate([(1.0 - p)[:, None], p[:, None] * q], axis=1)

    def leaves(self) -> tuple[np.ndarray, np.ndarray]:
        """All known voxels, pruned leaves expanded: centres [N, 3] and log-odds [N].

        pyoctomap's own ``extractPointCloud`` shifts unpruned leaves by half a voxel (1.2.2), so
        the leaves are walked here and each value is read with ``search``.
        """
        centres, values = [], []
        with self._lock:
            for leaf in self.tree.begin_leafs():
                c = np.asarray(leaf.getCoordinate(), dtype=np.float64)
                node = self.tree.search(c)
                if node is None:
                    continue
                n = max(1, int(round(leaf.getSize() / self.resolution)))
                if n == 1:
                    centres.append(c[None])
                else:
                    ax = (np.arange(n) - (n - 1) / 2.0) * self.resolution
                    centres.append(
                        np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3) + c
                    )
                values.append(np.full(len(centres[-1]), node.getLogOdds()))
        if not centres:
            return np.zeros((0, 3)), np.zeros(0)
        keys = self._keys(np.concatenate(centres))
        return (keys + 0.5) * self.resolution, np.concatenate(values)

    def _centres(self) -> tuple[np.ndarray, np.ndarray]:
        centres, values = self.leaves()
        occupied = values >= logit(self.config.occupancy_threshold)
        return centres[occupied], centres[~occupied]

    def occupied_points(self, label: int | None = None) -> np.ndarray:
        """[N, 3] occupied voxel centres, optionally those whose likeliest class is ``label``."""
        occ, _ = self._centres()
        if label is None or len(occ) == 0:
            return occ
        packed = self._pack(self._keys(occ))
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
        """Voxels along each ray up to the first occupied one or ``max_range`` (Python ray walk)."""
        o, d, t = check_rays(origins, directions, max_range)
        inv = 1.0 / self.resolution
        offsets, keys = [0], []
        for r in range(len(o)):
            walk = list(ray_walk(o[r] * inv, d[r], float(t[r] * inv)))
            states = self.state_of_keys(np.array(walk, dtype=np.int64))
            stop = np.flatnonzero(states == OCCUPIED)
            n = int(stop[0]) + 1 if len(stop) else len(walk)
            keys.extend(walk[:n])
            offsets.append(len(keys))
        k = np.array(keys, dtype=np.int64).reshape(-1, 3)
        centres = (k + 0.5) * self.resolution
        probs = self.class_probs(centres)
        return RayRuns(
            np.array(offsets, dtype=np.int64), centres, self.state(centres), 1.0 - probs[:, 0], probs
        )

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
            self._sem_keys = np.asarray(state["semantic_keys"], dtype=np.int64).copy()
            self._sem_h = np.asarray(state["semantic_logodds"], dtype=np.float32).copy()
