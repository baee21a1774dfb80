"""One planning step: build the planning context, let the planner choose, check what it chose.

The planner gets a :class:`~octosplat.core.planning.PlanningContext` and makes or takes its
candidates (:mod:`octosplat.planning.candidates`: sampling -> reachability -> collision filter ->
gains -> top K). Whatever it returns is checked with the context's motion check from the
current configuration on and cut at the first motion through an obstacle, so no planner can
send the arm through one. :func:`plan_step` returns the viewpoints to execute and the time
spent in every stage; it moves nothing.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from octosplat.core.interfaces import GainMetric, OccupancyMap, Planner
from octosplat.core.planning import PlanningContext
from octosplat.core.types import CameraIntrinsics, Target, Viewpoint
from octosplat.planning.candidates import (
    EXPLORATION_KINDS,
    merge_near_duplicates,
    normalise_per_category,
    top_k,
)
from octosplat.planning.context import CANDIDATE_STAGES, PlanningStep
from octosplat.planning.sampling import SamplerConfig
from octosplat.planning.voxels import informative_voxels, ray_directions
from octosplat.robot.reachability import ReachabilityTable

log = logging.getLogger(__name__)

STAGES = (*CANDIDATE_STAGES, "planner")
"""Timed stages of a step: the candidate stages (0 s when the planner did not ask for the
standard candidates) and the planner's own work."""


@dataclass
class PlanStepResult:
    """What one planning step produced.

    Attributes:
        viewpoints: the viewpoints to execute, in order, each reachable collision free from
            the previous one (the first from the current configuration).
        candidates: the scored top-K candidates ``ctx.candidates()`` returned (normalised
            gains; empty when the planner did not ask for them).
        frontiers: the frontier targets sampled around (exploration ``target_id`` indexes it).
        raw_gains: [K] gains of ``candidates`` before normalisation.
        timings: seconds spent per stage (:data:`STAGES`), in each gain metric
            (``gains.exploration``, ``gains.exploitation``), in checking the plan (``check``)
            and in total.
        counts: candidates left after each stage (``reachable``: after merging near duplicates),
            what the filter dropped, how many of the scored ones were exploration (incl.
            bootstrap) and exploitation candidates, how many viewpoints are executed and how
            many the plan check cut off (``cut``).
    """

    viewpoints: list[Viewpoint]
    candidates: list[Viewpoint]
    frontiers: list[Target]
    raw_gains: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


def executable_prefix(
    ctx: PlanningContext, plan: Sequence[Viewpoint], planner: str = "planner"
) -> list[Viewpoint]:
    """The longest start of ``plan`` the arm can execute: every viewpoint has finite joints [6]
    and ``ctx.edge_ok`` accepts every motion, from ``ctx.current`` to the first viewpoint (only
    its goal when the current joints are unknown) and on from each to the next.

    A cut is logged as a warning naming ``planner``.
    """
    plan = list(plan)
    n = len(plan)
    for i, vp in enumerate(plan):
        q = getattr(vp, "joints", None)
        if not isinstance(vp, Viewpoint) or q is None or np.shape(q) != (6,) or not np.all(np.isfinite(q)):
            log.warning(
                "%s: plan entry %d is not a viewpoint with joints [6]; the plan is cut there", planner, i
            )
            n = i
            break
    if n == 0:
        return []
    q = np.stack([np.asarray(vp.joints, dtype=np.float64) for vp in plan[:n]])
    start = q[0] if ctx.current.joints is None else np.asarray(ctx.current.joints, dtype=np.float64)
    ok = np.asarray(ctx.edge_ok(np.vstack([start[None], q[:-1]]), q), dtype=bool)
    if not ok.all():
        bad = int(np.argmin(ok))
        log.warning(
            "%s: the motion to plan entry %d collides; %d of %d viewpoints kept", planner, bad, bad, len(plan)
        )
        n = bad
    return plan[:n]


def plan_step(
    occupancy: OccupancyMap,
    table: ReachabilityTable,
    planner: Planner,
    gains: Mapping[str, GainMetric],
    current: Viewpoint,
    T_world_base: np.ndarray,
    config: SamplerConfig | None = None,
    targets: Sequence[Target] = (),
    intrinsics: CameraIntrinsics | None = None,
) -> PlanStepResult:
    """Build the context, plan, check the plan; return what to execute next.

    Args:
        occupancy: the (low-resolution) occupancy map.
        table: the arm's reachable poses (its ``model`` is the arm).
        planner: any :class:`Planner`; it gets the same context whatever its class.
        gains: ``{"exploration": UVC, "exploitation": OSAMCEP}`` metrics.
        current: the current viewpoint (camera pose and joints).
        T_world_base: [4, 4] mobile-base pose for this step.
        config: the ``sampler:`` section.
        targets: fruit targets (from :mod:`octosplat.planning.targets`).
        intrinsics: the camera, for the voxel sets (null: 60 deg, 4:3).

    Returns:
        The :class:`PlanStepResult`; no viewpoints when nothing reachable and free is left.
    """
    t_start = time.perf_counter()
    step = PlanningStep(occupancy, table, gains, current, T_world_base, config, targets, intrinsics)
    chosen = list(planner.plan(step.context))
    t_planned = time.perf_counter()
    timings = {s: step.timings.get(s, 0.0) for s in CANDIDATE_STAGES}
    timings.update(step.timings)
    timings["planner"] = max(t_planned - t_start - sum(timings[s] for s in CANDIDATE_STAGES), 0.0)
    executed = executable_prefix(step.context, chosen, planner.name)
    counts = dict(step.counts)
    counts["executed"] = len(executed)
    counts["cut"] = len(chosen) - len(executed)
    now = time.perf_counter()
    timings["check"] = now - t_planned
    timings["total"] = now - t_start
    return PlanStepResult(executed, list(step.best or []), step.frontiers, step.raw_gains, timings, counts)


__all__ = [
    "EXPLORATION_KINDS",
    "STAGES",
    "PlanStepResult",
    "executable_prefix",
    "informative_voxels",
    "merge_near_duplicates",
    "normalise_per_category",
    "plan_step",
    "ray_directions",
    "top_k",
]
