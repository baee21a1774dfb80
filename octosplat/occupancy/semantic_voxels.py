"""The semantic voxel map (``semantic_voxels``): SSMI-style class log-odds in blocked sparse voxels.

Integrates whole RGB-D frames in one vectorised call (compiled kernels, Python reference beside
them), and answers states, class distributions, frontiers, ray runs and collisions. The sensor
model and the choices made against the reference code are documented in
:mod:`octosplat.occupancy.sensor_model`; rays follow OctoMap's discretised insertion.

One frame is integrated as OctoMap's discretised ``insertPointCloud`` does (in double precision,
where OctoMap rounds points to float32; its labels agree with OctoMap's on >= 99% of the voxels
either observes, tests/occupancy/test_octomap.py). Valid depth
pixels (finite, > 0) are back-projected and reduced to the voxels they fall in. A voxel whose
centre lies within ``max_range`` (Euclidean, from the camera centre) is a hit, and its ray runs to
its centre; the ray towards a farther voxel's centre is cut at ``max_range`` and carves free
space only. Every voxel a ray crosses before the voxel holding its end gets free evidence, every
hit voxel gets the hit of its points' majority label, and a voxel is updated at most once per
frame, a hit winning over free space.

Frames without labels (the unlabelled policy): hits add the hit increment marginalised over a
uniform label to every class, so occupancy rises as for a labelled hit and the class
distribution is left as it was.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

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
from octosplat.core.types import NUM_CLASSES, CameraIntrinsics, Frame, check_rigid, measured_depth
from octosplat.occupancy.blocks import KEY_LIMIT, BlockGrid, GridUndo
from octosplat.occupancy.collision import check_points, segments_touch, spheres_touch
from octosplat.occupancy.frontiers import cluster_centroids
from octosplat.occupancy.inputs import check_depth, check_rays, check_semantics
from octosplat.occupancy.kernels import get_kernels
from octosplat.occupancy.sensor_model import SemanticSensorModel, categorical, logit

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]


class SemanticVoxelConfig(PluginConfig):
    """Config of :class:`SemanticVoxelMap`; defaults are the paper's and the SSMI reference's."""

    type: Literal["semantic_voxels"] = "semantic_voxels"
    resolution: float = Field(
        0.05,
        ge=1e-3,
        le=10.0,
        description="Voxel edge in metres (the paper: 0.05 hybrid, 0.01 OctoMap baseline).",
    )
    max_range: float = Field(
        1.0,
        gt=0,
        le=100.0,
        description="Points farther than this (m, from the camera centre) only carve free space up to it.",
    )
    psi: float = Field(1.0, description="Log-odds added to the observed class on a hit.")
    phi: float = Field(-0.1, description="Log-odds added to the other classes on a hit and to all on a pass.")
    clamp_min: float = Field(1e-4, gt=0, lt=0.5, description="Lower clamp of each class, as a probability.")
    clamp_max: float = Field(0.9999, gt=0.5, lt=1, description="Upper clamp of each class, as a probability.")
    occupancy_threshold: float = Field(
        0.5, gt=0, lt=1, description="A known voxel is occupied when its occupancy probability reaches this."
    )
    bounds_min: Vec3 | None = Field(
        None, description="Lower corner (m) of the mapped box; null: start empty."
    )
    bounds_max: Vec3 | None = Field(
        None, description="Upper corner (m) of the mapped box; null: start empty."
    )
    growth: Literal["grow", "clip"] = Field(
        "grow",
        description="grow: the map extends to new observations; clip: points outside the bounds are dropped.",
    )
    max_extent: float = Field(
        50.0,
        gt=0,
        le=1000.0,
        description="Largest size (m) the map grows to per axis; beyond it points are clipped.",
    )
    shared_ray_start: float = Field(
        0.5,
        ge=0,
        lt=1,
        description="A ray cut at max_range that ends in the voxel of an earlier one is walked only from "
        "this fraction of its length on (the earlier ray covers the inner part); 0: all whole, as OctoMap.",
    )
    block_size: Literal[4, 8, 16, 32] = Field(8, description="Voxels per block edge of the sparse storage.")
    frontier_cluster_size: float = Field(
        0.2, gt=0, description="Cell edge (m) of the voxel grid that groups frontier voxels into centroids."
    )
    frontier_min_voxels: int = Field(3, ge=1, description="Frontier clusters with fewer voxels are dropped.")
    kernel: Literal["native", "reference"] = Field(
        "native", description="native: compiled OpenMP kernels; reference: the slow Python twins."
    )
    num_threads: int = Field(0, ge=0, description="OpenMP threads of the compiled kernels (0: all cores).")

    @model_validator(mode="after")
    def _consistent(self) -> SemanticVoxelConfig:
        if self.psi <= self.phi:
            raise ValueError(f"psi ({self.psi}) must exceed phi ({self.phi}) for a hit to favour its class")
        if (self.bounds_min is None) != (self.bounds_max is None):
            raise ValueError("bounds_min and bounds_max must be given together")
        if self.bounds_min is not None and any(a >= b for a, b in zip(self.bounds_min, self.bounds_max)):
            raise ValueError(f"bounds_min {self.bounds_min} must be below bounds_max {self.bounds_max}")
        if self.growth == "clip" and self.bounds_min is None:
            raise ValueError("growth 'clip' needs bounds_min and bounds_max")
        return self

    def sensor_model(self, num_classes: int = NUM_CLASSES) -> SemanticSensorModel:
        """The log-odds increments and clamps this config describes."""
        return SemanticSensorModel(
            num_classes=num_classes,
            psi=self.psi,
            phi=self.phi,
            l_min=logit(self.clamp_min),
            l_max=logit(self.clamp_max),
            occupancy_threshold=logit(self.occupancy_threshold),
        )


class SemanticVoxelMap(OccupancyMap):
    """Semantic occupancy in blocked sparse voxels; see the module docstring for the update.

    Attributes:
        resolution: voxel edge, metres.
        model: the sensor model (increments, clamps, threshold).
        grid: the block storage.
        frames: number of frames integrated.
    """

    name: ClassVar[str] = "semantic_voxels"
    Config: ClassVar[type[PluginConfig]] = SemanticVoxelConfig

    def __init__(
        self, config: SemanticVoxelConfig | None = None, context: BuildContext | None = None
    ) -> None:
        super().__init__(config or SemanticVoxelConfig(), context)
        cfg: SemanticVoxelConfig = self.config  # type: ignore[assignment]
        self.resolution = float(cfg.resolution)
        self.inv_res = 1.0 / self.resolution
        self.model = cfg.sensor_model()
        self.num_classes = self.model.num_classes
        self.grid = BlockGrid(cfg.block_size, self.num_classes, self.model.prior)
        self.kernels = get_kernels(cfg.kernel, cfg.num_threads)
        self.frames = 0
        self._lock = threading.RLock()
        self._undo: tuple[GridUndo, int, tuple[np.ndarray, np.ndarray] | None] | None = None
        self._extent: tuple[np.ndarray, np.ndarray] | None = None
        self._bounds = None
        if cfg.bounds_min is not None:
            lo = np.floor(np.asarray(cfg.bounds_min) * self.inv_res).astype(np.int64)
            hi = np.ceil(np.asarray(cfg.bounds_max) * self.inv_res).astype(np.int64)
            self._bounds = (lo, hi)
            self._extent = (lo.copy(), hi.copy())
        m = self.model
        self._params = np.array([m.psi, m.phi, m.l_min, m.l_max, m.unlabelled_hit, m.prior], dtype=np.float32)

    # ------------------------------------------------------------------------------ integration
    def integrate(self, frame: Frame) -> IntegrationStats:
        """Insert one frame (labels optional: the unlabelled policy applies). Never raises on bad pixels.

        A :class:`Frame` validated its arrays and pose on construction, so they are not checked again.
        """
        t0 = time.perf_counter()
        depth = measured_depth(frame.depth)  # the kernels take only finite depth > 0 as a hit
        labels = None if frame.labels is None else np.ascontiguousarray(frame.labels, dtype=np.int64)
        conf = None if frame.confidence is None else np.ascontiguousarray(frame.confidence, dtype=np.float32)
        return self._integrate_image(depth, frame.intrinsics, frame.T_world_cam, labels, conf, t0)

    def integrate_depth(
        self,
        depth: np.ndarray,
        intrinsics: CameraIntrinsics,
        T_world_cam: np.ndarray,
        labels: np.ndarray | None = None,
        confidence: np.ndarray | None = None,
    ) -> IntegrationStats:
        """Insert a depth image [H, W] (metres, z-depth) seen from ``T_world_cam`` (OpenCV axes).

        Args:
            depth: [H, W] float z-depth; NaN, inf, zero and negative pixels are ignored and counted.
            intrinsics: the pinhole camera, W x H.
            T_world_cam: [4, 4] rigid camera-to-world transform.
            labels: [H, W] int class ids in [0, C) or None.
            confidence: [H, W] float weights in [0, 1] of the label votes, or None (weight 1).

        Raises:
            ValidationError: naming the field for a wrong shape, dtype, label or a non-rigid pose.
        """
        t0 = time.perf_counter()
        T = check_rigid(T_world_cam, "T_world_cam")
        depth = check_depth(depth, intrinsics)
        labels, confidence = check_semantics(labels, confidence, depth.shape, self.num_classes)
        return self._integrate_image(depth, intrinsics, T, labels, confidence, t0)

    def _integrate_image(self, depth, intrinsics, T, labels, confidence, t0: float) -> IntegrationStats:
        with self._lock:
            if self._origin_unusable(T[:3, 3]):
                return self._drop(int(np.isfinite(depth).sum()), t0)
            k = intrinsics
            ends = self.kernels.frame_ends_depth(
                depth,
                labels,
                confidence if labels is not None else None,
                np.array([k.fx, k.fy, k.cx, k.cy]),
                T,
                self.inv_res,
                self.config.max_range,
                self.num_classes,
                self.config.shared_ray_start,
            )
            return self._apply(ends, T[:3, 3], labels is not None, t0)

    def integrate_points(
        self,
        points: np.ndarray,
        origin: np.ndarray,
        labels: np.ndarray | None = None,
        confidence: np.ndarray | None = None,
    ) -> IntegrationStats:
        """Insert world points [N, 3] (metres) measured from sensor ``origin`` [3].

        Rows with a non-finite coordinate are ignored and counted in ``rejected_depth``.

        Raises:
            ValidationError: naming ``points``, ``origin``, ``labels`` or ``confidence``.
        """
        t0 = time.perf_counter()
        pts = check_points(points, "points")
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValidationError("origin", o.tolist(), "a finite [3] sensor position in metres")
        labels, confidence = check_semantics(labels, confidence, (len(pts),), self.num_classes)
        with self._lock:
            if self._origin_unusable(o):
                return self._drop(int(np.isfinite(pts).all(axis=1).sum()), t0)
            ends = self.kernels.frame_ends_points(
                np.ascontiguousarray(pts),
                o,
                labels,
                confidence if labels is not None else None,
                self.inv_res,
                self.config.max_range,
                self.num_classes,
                self.config.shared_ray_start,
            )
            return self._apply(ends, o, labels is not None, t0)

    def _origin_unusable(self, origin: np.ndarray) -> bool:
        reach = (np.abs(origin) + self.config.max_range) * self.inv_res + 2
        return bool(np.any(reach >= KEY_LIMIT))

    def _drop(self, n_points: int, t0: float) -> IntegrationStats:
        log.warning(
            "camera lies outside the representable map (|key| >= %d): %d points clipped", KEY_LIMIT, n_points
        )
        return IntegrationStats(points=0, clipped=n_points, seconds=time.perf_counter() - t0)

    def _apply(self, ends: tuple, origin: np.ndarray, labelled: bool, t0: float) -> IntegrationStats:
        keys, votes, hits, counts, starts = ends
        stats = IntegrationStats(
            points=int(counts[0]), rejected_depth=int(counts[1]), out_of_range=int(counts[2])
        )
        if len(keys):
            O = origin * self.inv_res
            R = self.config.max_range * self.inv_res
            lo, hi = counts[3:6].copy(), counts[6:9].copy()
            if self._undo is not None:
                self._undo[0].keep_box(lo, hi)  # every voxel this frame's rays can reach
            box = self._admit(lo, hi)
            if box is None:
                stats.clipped = int(hits.sum())
            else:
                self.frames += 1
                g = self.grid
                g.reserve(g.blocks_in_box(np.maximum(lo, box[0]), np.minimum(hi, box[1])))
                g.visits[: g.count * g.voxels_per_block // 64] = 0
                first = True
                while True:
                    alloc = np.array([g.count, g.capacity], dtype=np.int64)
                    out = self.kernels.apply_frame(
                        O,
                        keys,
                        votes,
                        hits,
                        starts,
                        R,
                        g.view(*box),
                        g.block_coords,
                        alloc,
                        g.pool,
                        g.visits,
                        self._params,
                        self.frames,
                        labelled,
                    )
                    g.count = int(alloc[0])
                    if first:
                        stats.clipped, first = int(out[2]), False
                    if not out[3]:
                        break
                    g.reserve(g.capacity)
        if stats.clipped:
            log.warning("%d points outside the map's bounds were clipped", stats.clipped)
        stats.seconds = time.perf_counter() - t0
        return stats

    def _admit(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The clip box [lo, hi) of voxel keys this frame may touch, after the growth policy."""
        cfg = self.config
        if cfg.growth == "clip":
            b_lo, b_hi = self._bounds
            lo2, hi2 = np.maximum(lo, b_lo), np.minimum(hi, b_hi)
            if np.any(hi2 <= lo2):
                return None
            self.grid.cover(lo2, hi2, margin=0)
            return b_lo, b_hi
        limit = max(1, int(cfg.max_extent * self.inv_res))
        if self._extent is None:
            new_lo, new_hi = lo.copy(), hi.copy()
            for a in range(3):
                if new_hi[a] - new_lo[a] > limit:
                    centre = (lo[a] + hi[a]) // 2
                    new_lo[a], new_hi[a] = centre - limit // 2, centre - limit // 2 + limit
        else:
            cur_lo, cur_hi = self._extent
            new_lo, new_hi = np.minimum(cur_lo, lo), np.maximum(cur_hi, hi)
            for a in range(3):
                if new_hi[a] - new_lo[a] > limit:
                    if lo[a] < cur_lo[a]:
                        new_lo[a] = max(lo[a], cur_hi[a] - limit)
                    new_hi[a] = min(new_hi[a], new_lo[a] + limit)
        self._extent = (new_lo, new_hi)
        c_lo, c_hi = np.maximum(lo, new_lo), np.minimum(hi, new_hi)
        if np.any(c_hi <= c_lo):
            return None
        self.grid.cover(c_lo, c_hi)
        return new_lo, new_hi

    # ------------------------------------------------------------------------------ read-outs
    def voxel_keys(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] int64 keys ``floor(p / resolution)`` of points [N, 3] (non-finite: far outside)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) * self.inv_res
        p = np.where(np.isfinite(p), p, 4.0 * KEY_LIMIT)
        return np.floor(np.clip(p, -4.0 * KEY_LIMIT, 4.0 * KEY_LIMIT)).astype(np.int64)

    def _known_index(self, keys: np.ndarray) -> np.ndarray:
        idx = self.grid.lookup(keys)
        known = idx >= 0
        known[known] = self.grid.stamp[idx[known]] > 0
        return np.where(known, idx, -1)

    def _states_of_index(self, idx: np.ndarray | None, n: int = 0) -> np.ndarray:
        """States of pool voxels ``idx`` (-1: unknown), or of the first ``n``; the kernels decide, so
        queries, ray casts and frontiers all agree on voxels at the threshold."""
        if idx is not None and len(idx) == 0:
            return np.zeros(0, dtype=np.int8)
        return self.kernels.voxel_states(self.grid.pool, idx, n, self.model.occupancy_threshold)

    def state_of_keys(self, keys: np.ndarray) -> np.ndarray:
        """[N] int8 UNKNOWN / FREE / OCCUPIED of voxel keys [N, 3]."""
        with self._lock:
            return self._states_of_index(self._known_index(keys))

    def state(self, points: np.ndarray) -> np.ndarray:
        """[N] int8 state of the voxels containing ``points`` [N, 3] (metres; outside: UNKNOWN)."""
        return self.state_of_keys(self.voxel_keys(check_points(points, "points")))

    def logodds(self, points: np.ndarray) -> np.ndarray:
        """[N, C] float32 class log-odds against free of the voxels holding ``points`` (prior if unknown)."""
        with self._lock:
            idx = self._known_index(self.voxel_keys(check_points(points, "points")))
            out = np.full((len(idx), self.num_classes), self.model.prior, dtype=np.float32)
            out[idx >= 0] = self.grid.logodds[idx[idx >= 0]]
            return out

    def class_probs(self, points: np.ndarray) -> np.ndarray:
        """[N, 1 + C] float64 ``softmax([0, h])`` (free first) of the voxels containing ``points``."""
        return categorical(self.logodds(points))

    def occupied_points(self, label: int | None = None) -> np.ndarray:
        """[N, 3] centres of occupied voxels, optionally only those whose likeliest class is ``label``."""
        with self._lock:
            n = self.grid.used
            if n == 0:
                return np.zeros((0, 3))
            sel = np.flatnonzero(self._states_of_index(None, n) == OCCUPIED)
            if label is not None:
                sel = sel[np.argmax(self.grid.logodds[sel], axis=1) == int(label)]
            return self._pool_centres(sel)

    def _pool_centres(self, sel: np.ndarray) -> np.ndarray:
        B, s = self.grid.block_size, self.grid.shift
        block, local = sel >> (3 * s), sel & (B**3 - 1)
        offs = np.stack([local >> (2 * s), (local >> s) & (B - 1), local & (B - 1)], axis=1)
        keys = self.grid.block_coords[block] * B + offs
        return (keys + 0.5) * self.resolution

    def dense_states(self) -> tuple[np.ndarray, np.ndarray]:
        """States over the whole block grid: ([X, Y, Z] int8, [3] int64 key of element (0, 0, 0))."""
        with self._lock:
            g = self.grid
            lo, _ = g.key_box()
            B = g.block_size
            gx, gy, gz = g.block_index.shape
            blocks = np.full((gx, gy, gz, B, B, B), UNKNOWN, dtype=np.int8)
            if g.num_blocks:
                st = self._states_of_index(None, g.used).reshape(-1, B, B, B)
                rel = g.block_coords[: g.count] - g.origin
                blocks[rel[:, 0], rel[:, 1], rel[:, 2]] = st
            dense = blocks.transpose(0, 3, 1, 4, 2, 5).reshape(gx * B, gy * B, gz * B)
            return dense, lo

    def frontier_voxels(self) -> np.ndarray:
        """[F, 3] centres of frontier voxels: FREE with OCCUPIED and UNKNOWN among the 26 neighbours."""
        states, lo = self.dense_states()
        if states.size == 0:
            return np.zeros((0, 3))
        keys = np.argwhere(self.kernels.frontier_mask(states)) + lo
        return (keys + 0.5) * self.resolution

    def frontiers(self) -> np.ndarray:
        """[M, 3] frontier centroids: frontier voxels grouped by a ``frontier_cluster_size`` grid."""
        cfg = self.config
        return cluster_centroids(self.frontier_voxels(), cfg.frontier_cluster_size, cfg.frontier_min_voxels)

    # ------------------------------------------------------------------------------ rays
    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float | np.ndarray) -> RayRuns:
        """Voxels along each ray up to its first occupied voxel (included) or ``max_range`` m.

        Args:
            origins: [R, 3] ray origins, metres (world).
            directions: [R, 3] directions (normalised here; zero or non-finite is an error).
            max_range: a range in metres, or one per ray [R]; a voxel is listed when the ray enters
                it within this distance.

        Returns:
            :class:`RayRuns` in CSR form, voxels ordered from the origin outwards; voxels outside
            the mapped region are UNKNOWN with ``p_occ`` 0.5 and the prior class distribution.
        """
        o, d, t = check_rays(origins, directions, max_range)
        with self._lock:
            offsets, centres, state, p_occ, probs = self.kernels.cast_rays(
                o * self.inv_res,
                d,
                t * self.inv_res,
                self.grid.view(),
                self.grid.pool,
                self.resolution,
                self.model.occupancy_threshold,
                self.model.prior,
            )
        return RayRuns(offsets, centres, state, p_occ, probs)

    # ------------------------------------------------------------------------------ collisions
    def collides(self, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """[N] bool: a sphere of ``radius`` m at each point overlaps occupied or unknown space."""
        return spheres_touch(self.state_of_keys, points, radius, self.resolution)

    def segments_collide(self, starts: np.ndarray, ends: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """[N] bool: the sphere swept along each segment touches occupied or unknown space."""
        return segments_touch(self.state_of_keys, starts, ends, radius, self.resolution)

    def segment_collides(self, start: np.ndarray, end: np.ndarray, radius: float = 0.0) -> bool:
        """Whether the sphere swept from ``start`` [3] to ``end`` [3] touches occupied/unknown space."""
        return bool(self.segments_collide(np.asarray(start)[None], np.asarray(end)[None], radius)[0])

    # ------------------------------------------------------------------------------ summaries
    def counts(self) -> dict[str, int]:
        """Numbers of known free and occupied voxels and of allocated blocks."""
        with self._lock:
            st = self._states_of_index(None, self.grid.used)
            occ, free = int((st == OCCUPIED).sum()), int((st == FREE).sum())
            return {"free": free, "occupied": occ, "blocks": self.grid.num_blocks}

    def memory_bytes(self) -> int:
        """Bytes held by the storage."""
        return self.grid.nbytes()

    # ------------------------------------------------------------------------------ undoable updates
    def begin_update(self) -> None:
        """Start an undoable update; it keeps pre-images of the blocks each frame's ray box holds
        (the cost of one frame, not of the map)."""
        with self._lock:
            extent = None if self._extent is None else (self._extent[0].copy(), self._extent[1].copy())
            self._undo = (GridUndo(self.grid), self.frames, extent)

    def commit_update(self) -> None:
        """Keep the update; drop its pre-images."""
        with self._lock:
            self._undo = None

    def rollback_update(self) -> None:
        """Put the map back bit for bit as :meth:`begin_update` found it.

        Raises:
            RuntimeError: when no update was begun.
        """
        with self._lock:
            if self._undo is None:
                raise RuntimeError("SemanticVoxelMap.rollback_update without begin_update")
            undo, self.frames, self._extent = self._undo
            self._undo = None
            self.grid = undo.grid
            undo.restore()

    def nonfinite_fields(self) -> list[str]:
        """``["logodds"]`` when a voxel holds a NaN or inf log-odds, else ``[]``; during an update
        only the blocks it may have written are read."""
        with self._lock:
            g = self.grid
            if self._undo is None:
                values = g.logodds[: g.used]
            else:
                blocks = g.pool.reshape(g.capacity, g.voxels_per_block, self.num_classes + 1)
                values = blocks[self._undo[0].touched(), :, : self.num_classes]
            return [] if bool(np.isfinite(values).all()) else ["logodds"]

    # ------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Config, storage arrays and counters (numpy arrays and plain values only)."""
        with self._lock:
            state = {f"grid.{k}": v for k, v in self.grid.state_dict().items()}
            state["config"] = self.config.model_dump(mode="json")
            state["frames"] = self.frames
            state["num_classes"] = self.num_classes
            if self._extent is not None:
                state["extent"] = np.stack(self._extent)
            return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the resolution and class count must match this map's.

        Raises:
            ValidationError: naming the entry that does not match.
        """
        saved = state.get("config", {})
        if float(saved.get("resolution", self.resolution)) != self.resolution:
            raise ValidationError("state.config.resolution", saved.get("resolution"), f"{self.resolution}")
        if int(state.get("num_classes", self.num_classes)) != self.num_classes:
            raise ValidationError("state.num_classes", state.get("num_classes"), f"{self.num_classes}")
        grid = BlockGrid(self.grid.block_size, self.num_classes, self.model.prior)
        try:
            grid.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("grid.")})
        except (KeyError, ValueError) as e:
            raise ValidationError("state.grid", str(e), "arrays written by state_dict()") from None
        with self._lock:
            self.grid = grid
            self.frames = int(state.get("frames", 0))
            ext = state.get("extent")
            self._extent = (
                None if ext is None else (np.asarray(ext[0], np.int64), np.asarray(ext[1], np.int64))
            )
