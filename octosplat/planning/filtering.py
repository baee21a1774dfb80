"""Collision filtering of candidate viewpoints against the occupancy map and the arm itself.

A candidate is dropped when, at its joint configuration or anywhere on the straight joint-space
path to it from the current configuration, a checked point of the arm (camera, flange, wrist,
forearm, elbow) touches an obstacle, or the arm breaks its self-collision rule.

Obstacles, and how the first views get through an unknown world:
    * occupied voxels always count: a sphere (``camera_radius`` for the camera centre,
      ``link_radius`` for the other points) touching one collides;
    * unknown voxels count only within ``unknown_margin`` of an occupied voxel, where unseen
      leaves and stems of an observed plant may hide. Before anything is observed no unknown
      voxel lies near an occupied one, so the bootstrap views pass; once a plant is seen, its
      unobserved inside blocks motion. A large ``unknown_margin`` makes every unknown voxel an
      obstacle as soon as anything has been observed;
    * the space the arm occupies now is free whatever the map says: within ``free_radius`` of
      any checked point of the current configuration nothing collides. The arm is there, so
      what the map puts there is foliage it already touches or noise; without this a camera
      resting against a leaf would block every motion, including the way out.
The map is only read; nothing here scores or orders viewpoints.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from octosplat.core.interfaces import OccupancyMap, PluginConfig
from octosplat.core.types import Viewpoint
from octosplat.robot.model import COLLISION_POINTS, ArmModel

log = logging.getLogger(__name__)

_NEAREST = 8


class CollisionConfig(PluginConfig):
    """Collision filtering of candidates (``sampler.collision``)."""

    camera_radius: float = Field(
        0.05, ge=0, description="Radius of the sphere about the camera centre, metres."
    )
    link_radius: float = Field(
        0.04, ge=0, description="Radius of the spheres about elbow, forearm, wrist and flange, metres."
    )
    check_links: bool = Field(True, description="Check the arm's points too, not only the camera.")
    check_path: bool = Field(
        True,
        description="Check the interpolated joint path from the current configuration, not only the goal.",
    )
    path_step: float = Field(
        0.1, gt=0, description="Largest joint change between checked path samples, radians."
    )
    unknown_margin: float = Field(
        0.10,
        ge=0,
        description="Unknown space is an obstacle within this distance of occupied voxels, metres "
        "(two voxels at 0.05 m: where unseen parts of an observed plant may be).",
    )
    free_radius: float = Field(
        0.15,
        ge=0,
        description="Space within this distance of the arm's current checked points is free, metres.",
    )


@dataclass
class FilterStats:
    """What one filtering pass removed.

    Attributes:
        checked: candidates checked.
        dropped_pose: candidates colliding at their own configuration.
        dropped_path: candidates free there but colliding on the way.
        samples: arm configurations checked.
    """

    checked: int = 0
    dropped_pose: int = 0
    dropped_path: int = 0
    samples: int = 0


class CollisionChecker:
    """Collision queries for one planning step: a fixed map, base pose and arm configuration.

    Args:
        occupancy: the occupancy map (read only).
        arm: the arm model.
        T_world_base: [4, 4] pose of the mobile base for this step.
        current_joints: [6] the arm's configuration now (None: no space counts as the arm's).
        config: the filtering config.
    """

    def __init__(
        self,
        occupancy: OccupancyMap,
        arm: ArmModel,
        T_world_base: np.ndarray,
        current_joints: np.ndarray | None,
        config: CollisionConfig | None = None,
    ) -> None:
        self.occupancy = occupancy
        self.arm = arm
        self.config = config or CollisionConfig()
        self.T_world_arm = np.asarray(T_world_base, dtype=np.float64) @ arm.T_base_arm
        self._here = None
        if current_joints is not None:
            frames = self.T_world_arm[None, None] @ arm.frame_poses(
                np.asarray(current_joints, dtype=np.float64)
            )
            self._here = cKDTree(arm.collision_points(frames)[0])
        occupied = np.asarray(occupancy.occupied_points(), dtype=np.float64).reshape(-1, 3)
        self._occupied = cKDTree(occupied) if len(occupied) else None
        self._half = 0.5 * float(occupancy.resolution)
        cfg = self.config
        names = COLLISION_POINTS if cfg.check_links else ("camera",)
        self._rows = np.array([COLLISION_POINTS.index(n) for n in names])
        self._radii = np.array([cfg.camera_radius if n == "camera" else cfg.link_radius for n in names])

    # -- points ------------------------------------------------------------------------------
    def _touch_occupied(self, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """[M] bool: the sphere at each point touches an occupied voxel cube (exact for the
        nearest few voxels, which covers radii up to about a voxel)."""
        hit = np.zeros(len(points), dtype=bool)
        if self._occupied is None or len(points) == 0:
            return hit
        bound = float(radius.max()) + self._half * np.sqrt(3.0) + 1e-9
        k = min(_NEAREST, self._occupied.n)
        dist, idx = self._occupied.query(points, k=k, distance_upper_bound=bound)
        dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
        found = np.isfinite(dist)
        centres = self._occupied.data[np.where(found, idx, 0)]
        gap = np.maximum(np.abs(points[:, None, :] - centres) - self._half, 0.0)
        touch = np.linalg.norm(gap, axis=2) <= radius[:, None]
        return np.any(touch & found, axis=1)

    def _nearest_occupied(self, points: np.ndarray, bound: float) -> np.ndarray:
        """[M] distance to the nearest occupied voxel centre (inf beyond ``bound`` metres)."""
        if self._occupied is None or len(points) == 0:
            return np.full(len(points), np.inf)
        return self._occupied.query(points, k=1, distance_upper_bound=bound)[0]

    def points_collide(self, points: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
        """[M] bool for world points [M, 3] with sphere radii [M] (or one radius), metres."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(points),))
        hit = np.zeros(len(points), dtype=bool)
        away = np.ones(len(points), dtype=bool)
        if self._here is not None and len(points):
            away = self._here.query(points, k=1)[0] > self.config.free_radius
        # One nearest-centre query decides which points can touch an occupied voxel and which
        # are near enough to one for unknown space to count.
        touch_reach = radius + self._half * np.sqrt(3.0)
        near_reach = radius + self.config.unknown_margin
        d = np.full(len(points), np.inf)
        d[away] = self._nearest_occupied(
            points[away], float(np.maximum(touch_reach, near_reach).max()) + 1e-9
        )
        close = np.flatnonzero(d <= touch_reach)
        hit[close] = self._touch_occupied(points[close], radius[close])
        maybe = ~hit & (d <= near_reach)
        for r in np.unique(radius[maybe]):
            sel = np.flatnonzero(maybe & (radius == r))
            hit[sel] = np.asarray(self.occupancy.collides(points[sel], float(r)), dtype=bool)
        return hit

    # -- configurations and paths ------------------------------------------------------------------
    def configs_collide(self, q: np.ndarray) -> np.ndarray:
        """[K] bool: configurations ``q`` [K, 6] touch an obstacle or break the self-collision rule."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 6)
        if len(q) == 0:
            return np.zeros(0, dtype=bool)
        frames = self.arm.frame_poses(q)
        bad = ~self.arm.self_collision_free(frames)
        world = self.T_world_arm[None, None] @ frames
        pts = self.arm.collision_points(world)[:, self._rows]
        radii = np.broadcast_to(self._radii, pts.shape[:2])
        bad |= self.points_collide(pts.reshape(-1, 3), radii.reshape(-1)).reshape(pts.shape[:2]).any(axis=1)
        return bad

    def _steps(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """[K] samples per path so that no joint moves more than ``path_step`` between them."""
        return np.maximum(1, np.ceil(np.abs(q_to - q_from).max(axis=1) / self.config.path_step)).astype(
            np.int64
        )

    def segments_collide(
        self, q_from: np.ndarray, q_to: np.ndarray, include_start: bool = False, include_goal: bool = True
    ) -> np.ndarray:
        """[K] bool: the straight joint paths ``q_from`` [K, 6] (or [6]) -> ``q_to`` [K, 6] collide.

        Paths are sampled so that no joint moves more than ``path_step`` between samples; the
        start is checked only with ``include_start`` (the arm is there already), the goal unless
        ``include_goal`` is off (when it was checked on its own).
        """
        q_to = np.asarray(q_to, dtype=np.float64).reshape(-1, 6)
        q_from = np.broadcast_to(np.asarray(q_from, dtype=np.float64), q_to.shape)
        if len(q_to) == 0:
            return np.zeros(0, dtype=bool)
        steps = self._steps(q_from, q_to)
        first = 0 if include_start else 1
        counts = steps + int(include_goal) - first
        owner = np.repeat(np.arange(len(q_to)), counts)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        j = np.arange(counts.sum()) - np.repeat(offsets, counts) + first
        t = (j / steps[owner])[:, None]
        bad = self.configs_collide(q_from[owner] * (1.0 - t) + q_to[owner] * t)
        return np.bincount(owner, weights=bad, minlength=len(q_to)) > 0

    # -- candidates -------------------------------------------------------------------------
    def filter(
        self, candidates: Sequence[Viewpoint], current_joints: np.ndarray | None
    ) -> tuple[list[Viewpoint], FilterStats]:
        """The candidates (with joints) that are collision free, and what was dropped.

        Candidates without joints are dropped and counted as colliding at their pose.
        """
        stats = FilterStats(checked=len(candidates))
        with_q = [vp for vp in candidates if vp.joints is not None]
        stats.dropped_pose = len(candidates) - len(with_q)
        if not with_q:
            return [], stats
        q = np.stack([np.asarray(vp.joints, dtype=np.float64) for vp in with_q])
        at_pose = self.configs_collide(q)
        stats.dropped_pose += int(at_pose.sum())
        stats.samples = len(q)
        keep = ~at_pose
        if self.config.check_path and current_joints is not None and keep.any():
            idx = np.flatnonzero(keep)
            start = np.asarray(current_joints, dtype=np.float64)
            on_path = self.segments_collide(start, q[idx], include_goal=False)
            keep[idx[on_path]] = False
            stats.dropped_path = int(on_path.sum())
            stats.samples += int(self._steps(start, q[idx]).sum()) - len(idx)
        return [vp for vp, k in zip(with_q, keep) if k], stats
