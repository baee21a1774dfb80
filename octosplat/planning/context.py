"""The services behind one step's :class:`~octosplat.core.planning.PlanningContext`.

:class:`PlanningStep` builds the context a planner is handed and supplies its candidates
(the standard chain of :mod:`octosplat.planning.candidates`, run once on demand), voxel sets
and motion check, recording how long each stage took and what it kept. It chooses nothing.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import GainMetric, OccupancyMap
from octosplat.core.planning import JointsLike, PlanningContext
from octosplat.core.types import CameraIntrinsics, Target, Viewpoint
from octosplat.planning import candidates as stages
from octosplat.planning.filtering import CollisionChecker
from octosplat.planning.sampling import SamplerConfig
from octosplat.planning.voxels import informative_voxels

CANDIDATE_STAGES = ("sampling", "reachability", "collision", "gains")
"""The stages of ``ctx.candidates()``, in order (their seconds are ``PlanningStep.timings``)."""

DEFAULT_CAMERA = CameraIntrinsics.from_fov(640, 480, 60.0)
"""The camera of the voxel sets when the context has no intrinsics."""


class PlanningStep:
    """One planning step's context and the record of what its services did.

    Args:
        occupancy: the (low-resolution) occupancy map.
        table: the arm's reachability table (its ``model`` is the arm).
        gains: ``{"exploration": UVC, "exploitation": OSAMCEP}`` metrics.
        current: the current viewpoint (camera pose and joints).
        T_world_base: [4, 4] mobile-base pose for this step.
        config: the ``sampler:`` section (None: its defaults).
        targets: fruit targets in the world frame.
        intrinsics: the pipeline's camera, or None.

    Attributes:
        context: the :class:`PlanningContext` to hand to the planner.
        timings: seconds per candidate stage (:data:`CANDIDATE_STAGES`) and per gain metric
            (``gains.exploration``, ``gains.exploitation``), for the stages that ran.
        counts: candidates left after each stage (``reachable``: after merging near duplicates),
            what the filter dropped, and how many scored ones were exploration (incl.
            bootstrap) and exploitation candidates.
        frontiers: the frontier targets sampled around (empty until the candidates are made).
        best: the candidates ``ctx.candidates()`` returned, or None when it was never called.
        raw_gains: [K] gains of ``best`` before normalisation.
    """

    def __init__(
        self,
        occupancy: OccupancyMap,
        table: Any,
        gains: Mapping[str, GainMetric],
        current: Viewpoint,
        T_world_base: np.ndarray,
        config: SamplerConfig | None = None,
        targets: Sequence[Target] = (),
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        self.config = config or SamplerConfig()
        self.timings: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.frontiers: list[Target] = []
        self.best: list[Viewpoint] | None = None
        self.raw_gains = np.zeros(0)
        self._checker: CollisionChecker | None = None
        self.context = PlanningContext(
            occupancy=occupancy,
            current=current,
            T_world_base=np.asarray(T_world_base, dtype=np.float64),
            targets=list(targets),
            arm=table.model,
            table=table,
            gains=gains,
            sampler=self.config,
            intrinsics=intrinsics,
            candidates=self.candidates,
            voxels=self.voxels,
            edge_ok=self.edge_ok,
        )

    @property
    def checker(self) -> CollisionChecker:
        """The step's collision queries (built on first use)."""
        if self._checker is None:
            self._checker = stages.collision_checker(self.context)
        return self._checker

    # -- services ------------------------------------------------------------------------------
    def candidates(self) -> list[Viewpoint]:
        """The scored, collision-free top-K candidates (made on the first call)."""
        if self.best is None:
            self.best = self._make_candidates()
        return list(self.best)

    def _make_candidates(self) -> list[Viewpoint]:
        ctx, counts, timings = self.context, self.counts, self.timings
        t = time.perf_counter()

        def lap(stage: str) -> None:
            nonlocal t
            now = time.perf_counter()
            timings[stage] = now - t
            t = now

        sampled = stages.sample(ctx)
        self.frontiers = sampled.frontiers
        counts["sampled"] = len(sampled.viewpoints)
        lap("sampling")

        reachable = stages.reachable(ctx, sampled.viewpoints)
        counts["reachable"] = len(reachable)
        lap("reachability")

        free, filtered = stages.collision_free(ctx, reachable, self.checker)
        counts["collision_free"] = len(free)
        counts["exploration"] = sum(vp.kind in stages.EXPLORATION_KINDS for vp in free)
        counts["exploitation"] = len(free) - counts["exploration"]
        counts["dropped_pose"], counts["dropped_path"] = filtered.dropped_pose, filtered.dropped_path
        lap("collision")

        raw = stages.score(ctx, free, self.frontiers, timings) if free else np.zeros(0)
        norm = stages.normalise_per_category(free, raw)
        for vp, g in zip(free, norm):
            vp.gain = float(g)
        order = stages.best_indices(norm, self.config.top_k)
        self.raw_gains = raw[order]
        counts["top_k"] = len(order)
        lap("gains")
        return [free[i] for i in order]

    def voxels(self, viewpoints: Sequence[Viewpoint]) -> list[np.ndarray]:
        """Per viewpoint, the unknown voxel ids its camera sees."""
        camera = self.context.intrinsics or DEFAULT_CAMERA
        return informative_voxels(self.context.occupancy, list(viewpoints), camera)

    def edge_ok(self, a: JointsLike, b: JointsLike) -> bool | np.ndarray:
        """Whether the straight joint motion ``a`` -> ``b`` is free (path and goal, or the goal
        alone without ``check_path``); see :attr:`PlanningContext.edge_ok`."""
        qa, qb = _joints(a, "a"), _joints(b, "b")
        single = qa.ndim == 1 and qb.ndim == 1
        try:
            qa, qb = np.broadcast_arrays(np.atleast_2d(qa), np.atleast_2d(qb))
        except ValueError:
            raise ValidationError(
                "edge_ok.b", f"{len(qb)} configurations", f"{len(qa)}, one, or [6]"
            ) from None
        if self.config.collision.check_path:
            ok = ~self.checker.segments_collide(qa, qb)
        else:
            ok = ~self.checker.configs_collide(qb)
        return bool(ok[0]) if single else ok


def _joints(x: JointsLike, name: str) -> np.ndarray:
    """[6] or [E, 6] float64 joints of a viewpoint or an array."""
    if isinstance(x, Viewpoint):
        if x.joints is None:
            raise ValidationError(
                f"edge_ok.{name}", "a viewpoint without joints", "a viewpoint with joints [6]"
            )
        x = x.joints
    q = np.asarray(x, dtype=np.float64)
    if q.ndim not in (1, 2) or q.shape[-1] != 6:
        raise ValidationError(f"edge_ok.{name}", f"joints of shape {q.shape}", "[6] or [E, 6] radians")
    return q


__all__ = ["CANDIDATE_STAGES", "DEFAULT_CAMERA", "PlanningStep"]
