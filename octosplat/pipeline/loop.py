"""The active-mapping loop: observe, segment, map (occupancy and splats in parallel), plan, execute.

Per base waypoint the loop collects up to ``mission.viewpoints_per_waypoint`` successful
viewpoints. After each one the whole run state is checkpointed atomically, so a killed run
resumes where it stopped and ends with the same maps as an uninterrupted one. A frame that
fails validation is skipped and counted; it never stops the run.

A mission over rows (``mission.rows``) visits each row's waypoints in turn and maps each row into
a splat submap of its own (:mod:`octosplat.pipeline.rows`): when the robot leaves a row, its
backbone is saved to the run folder and replaced by a fresh one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.types import SemanticClass, Viewpoint
from octosplat.pipeline.build import Components
from octosplat.pipeline.mapper import Mapper, MappingLog
from octosplat.pipeline.rows import (
    MissionRows,
    RowSubmaps,
    fresh_backbone,
    mission_rows,
    release,
    selected_waypoints,
)
from octosplat.pipeline.timing import ViewpointTiming

log = logging.getLogger(__name__)


@dataclass
class LoopState(MappingLog):
    """Everything the loop needs to continue after a checkpoint (plain data only): the
    :class:`~octosplat.pipeline.mapper.MappingLog` of what was mapped, and the mission's place.

    Attributes:
        waypoint_cursor: index into the visited waypoint list.
        successes: successful viewpoints at the current waypoint.
        failures: failed motions / rejected frames at the current waypoint.
        queue: planned viewpoints not executed yet.
        current: the camera's current viewpoint (pose and joints), or None before the first.
        done: the mission finished.
    """

    waypoint_cursor: int = 0
    successes: int = 0
    failures: int = 0
    queue: list[Viewpoint] = field(default_factory=list)
    current: Viewpoint | None = None
    done: bool = False

    # -- plain-data round trip for checkpoints ---------------------------------------------
    def as_tree(self) -> dict[str, Any]:
        """The state as nested dicts/lists/arrays."""
        return {
            "waypoint_cursor": self.waypoint_cursor,
            "successes": self.successes,
            "failures": self.failures,
            "queue": [_vp_tree(v) for v in self.queue],
            "current": None if self.current is None else _vp_tree(self.current),
            "viewpoints": self.viewpoints,
            "camera_path": [list(map(float, p)) for p in self.camera_path],
            "timings": self.timings,
            "counters": dict(self.counters),
            "done": self.done,
        }

    @classmethod
    def from_tree(cls, t: dict[str, Any]) -> LoopState:
        """Inverse of :meth:`as_tree`."""
        return cls(
            waypoint_cursor=int(t["waypoint_cursor"]),
            successes=int(t["successes"]),
            failures=int(t["failures"]),
            queue=[_vp_from_tree(v) for v in t["queue"]],
            current=None if t["current"] is None else _vp_from_tree(t["current"]),
            viewpoints=int(t["viewpoints"]),
            camera_path=[list(p) for p in t["camera_path"]],
            timings=list(t["timings"]),
            counters={k: int(v) for k, v in t["counters"].items()},
            done=bool(t["done"]),
        )


def _vp_tree(vp: Viewpoint) -> dict[str, Any]:
    return {
        "T_world_cam": np.asarray(vp.T_world_cam, dtype=np.float64),
        "kind": vp.kind,
        "target_id": vp.target_id,
        "joints": None if vp.joints is None else np.asarray(vp.joints, dtype=np.float64),
        "gain": float(vp.gain),
        "T_world_base": None if vp.T_world_base is None else np.asarray(vp.T_world_base, dtype=np.float64),
    }


def _vp_from_tree(t: dict[str, Any]) -> Viewpoint:
    return Viewpoint(
        T_world_cam=np.asarray(t["T_world_cam"], dtype=np.float64),
        kind=str(t["kind"]),
        target_id=None if t["target_id"] is None else int(t["target_id"]),
        joints=None if t["joints"] is None else np.asarray(t["joints"], dtype=np.float64),
        gain=float(t["gain"]),
        T_world_base=None if t["T_world_base"] is None else np.asarray(t["T_world_base"], dtype=np.float64),
    )


def gaussian_class_probs(backbone: Any) -> np.ndarray:
    """[N, C] numpy class probabilities of a backbone's Gaussians."""
    p = backbone.semantic_probs()
    if hasattr(p, "detach"):
        p = p.detach().float().cpu().numpy()
    return np.asarray(p, dtype=np.float64)


class ActiveLoop:
    """Runs the active-mapping mission over a scene's base waypoints: plan, execute, then map
    each frame through a :class:`~octosplat.pipeline.mapper.Mapper`.

    Args:
        config: the validated pipeline config.
        components: its built parts (:func:`~octosplat.pipeline.build.build_components`).
        on_viewpoint: called after every successful viewpoint with ``(loop, frame, timing)``;
            the run folder uses it to checkpoint, to record and to update a viewer.
        progress: an object with ``update(state, timing, total)`` (a progress bar), or None.
        submaps: where a mission over rows keeps the rows it has left (default: the run folder
            of the build context, :class:`~octosplat.pipeline.rows.RowSubmaps`).

    Raises:
        ValidationError: naming ``mission.waypoints`` or ``mission.rows`` when the scene has no
            such waypoints or rows.
    """

    def __init__(
        self,
        config: Any,
        components: Components,
        on_viewpoint=None,
        progress=None,
        submaps: RowSubmaps | None = None,
    ) -> None:
        self.config = config
        self.c = components
        self.on_viewpoint = on_viewpoint
        self.progress = progress
        self.state = LoopState()
        self.last_plan: Any = None
        """The :class:`~octosplat.planning.selection.PlanStepResult` of the latest planning step
        (scored candidates, frontiers, chosen viewpoints), or None before the first; not
        checkpointed."""
        self.rows: MissionRows | None = None
        """The mission's rows and their waypoints (None: one map of the scene's waypoints)."""
        self.submaps: RowSubmaps | None = None
        if config.mission.rows is None:
            self.waypoints = selected_waypoints(self.c.scene.base_waypoints(), config.mission.waypoints)
        else:
            self.rows = mission_rows(config, self.c.scene)
            self.waypoints = self.rows.waypoints
            self.submaps = submaps or RowSubmaps(self.c.context.out_dir, config.output.gaussians_ply)
        if not self.waypoints:
            raise ValidationError("scene", type(self.c.scene).__name__, "a scene with base waypoints")
        self.mapper = Mapper.from_config(config, components)

    def close(self) -> None:
        """Stop the mapping threads."""
        self.mapper.close()

    def row_at(self, cursor: int) -> int | None:
        """The row of waypoint ``cursor`` (None outside a mission over rows or past its end)."""
        if self.rows is None or not 0 <= cursor < len(self.waypoints):
            return None
        return self.rows.waypoint_rows[cursor]

    @property
    def current_row(self) -> int | None:
        """The row the robot maps now (None outside a mission over rows or once it is done)."""
        return self.row_at(self.state.waypoint_cursor)

    @property
    def total_viewpoints(self) -> int:
        """The most viewpoints the mission can take."""
        return len(self.waypoints) * self.config.mission.viewpoints_per_waypoint

    # -- one step ----------------------------------------------------------------------------
    def targets(self) -> list:
        """Fruit targets: DBSCAN clusters of fruit Gaussians (or fruit voxels without splats)."""
        from octosplat.planning.targets import targets_from_fruit_points, targets_from_occupancy

        cfg = self.config.sampler.targets
        if self.c.backbone is not None:
            if self.c.backbone.num_gaussians == 0:
                return []
            return targets_from_fruit_points(self.c.backbone.points(int(SemanticClass.FRUIT)), cfg)
        return targets_from_occupancy(self.c.occupancy, cfg)

    def _current(self, T_world_base: np.ndarray) -> Viewpoint:
        cur = self.state.current
        if cur is not None and cur.joints is not None:
            if cur.T_world_base is not None and np.allclose(cur.T_world_base, T_world_base):
                return cur
            q = np.asarray(cur.joints, dtype=np.float64)
        else:
            q = np.zeros(6)
        T = self.c.arm.camera_pose_world(q, T_world_base)
        return Viewpoint(T_world_cam=T, kind="current", joints=q, T_world_base=np.asarray(T_world_base))

    def plan(self, T_world_base: np.ndarray, timing: ViewpointTiming) -> list[Viewpoint]:
        """One planning step from the current maps; the viewpoints to execute next."""
        from octosplat.planning.selection import plan_step

        with timing.phase("planning"):
            current = self._current(T_world_base)
            result = plan_step(
                self.c.occupancy,
                self.c.table,
                self.c.planner,
                self.c.gains,
                current,
                T_world_base,
                config=self.config.sampler,
                targets=self.targets(),
                intrinsics=self.c.intrinsics,
            )
        for vp in result.viewpoints:
            vp.T_world_base = np.asarray(T_world_base, dtype=np.float64)
        self.last_plan = result
        log.debug("plan: %s -> %d viewpoints", result.counts, len(result.viewpoints))
        return list(result.viewpoints)

    def step(self) -> bool:
        """Execute one viewpoint (planning first when nothing is queued); False when done."""
        s, mission = self.state, self.config.mission
        if s.waypoint_cursor >= len(self.waypoints):
            s.done = True
            return False
        if s.successes >= mission.viewpoints_per_waypoint or s.failures > mission.max_failures_per_waypoint:
            self._next_waypoint()
            return True
        base = self.waypoints[s.waypoint_cursor]
        timing = ViewpointTiming(index=s.viewpoints, waypoint=s.waypoint_cursor, crop_row=self.current_row)
        if not s.queue:
            s.queue = self.plan(base, timing)
            if not s.queue:
                s.count("empty_plans")
                log.info("waypoint %d: nothing reachable and informative is left", s.waypoint_cursor)
                self._next_waypoint()
                return True
        vp = s.queue.pop(0)
        try:
            with timing.phase("execution"):
                frame = self.c.executor.execute(vp)
        except ValidationError as e:
            s.count("rejected_frames")
            s.failures += 1
            log.warning("frame rejected: %s", e)
            return True
        if frame is None:
            s.count("failed_motions")
            s.failures += 1
            return True
        frame = self.mapper.process(frame, s, timing)
        if frame is None:
            s.failures += 1
            return True
        if self.config.eval.coverage_curve and self.c.truth_scene is not None:
            from octosplat.eval.coverage import COLUMN, fruit_coverage
            from octosplat.pipeline.evaluate import fruit_points

            row = self.current_row
            scene = self.c.truth_scene if row is None else self.rows.scenes[row]
            truth = scene.ground_truth().points
            cover = fruit_coverage(fruit_points(self.c), truth, self.config.eval.threshold)
            s.timings[-1][COLUMN] = round(cover, 6)  # outside the timed phases
        s.current = vp
        s.successes += 1
        if self.on_viewpoint is not None:
            self.on_viewpoint(self, frame, timing)
        if self.progress is not None:
            self.progress.update(self, timing)
        return True

    def _next_waypoint(self) -> None:
        s = self.state
        left = self.current_row
        s.waypoint_cursor += 1
        s.successes = 0
        s.failures = 0
        s.queue = []
        if s.waypoint_cursor >= len(self.waypoints):
            s.done = True
        if left is not None and self.current_row != left:
            self._leave_row(left)

    def _leave_row(self, row: int) -> None:
        """Save row ``row``'s submap and put a fresh backbone in its place (for the next row, or
        an empty one once the mission is done), so one row's splats are in memory at a time."""
        n = self.c.backbone.num_gaussians
        viewpoints = sum(1 for t in self.state.timings if t.get("row") == row)
        folder = self.submaps.save(row, self.c.backbone, {"viewpoints": viewpoints})
        log.info("row %d: submap of %d Gaussians saved to %s", row, n, folder)
        release(self.c)
        self.c.backbone = fresh_backbone(self.config, self.c)

    def run(self) -> LoopState:
        """Step until the mission is done; returns the final state."""
        try:
            while self.step():
                pass
        finally:
            self.close()
        return self.state
