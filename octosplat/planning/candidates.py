"""The stages that make candidate viewpoints for a planning step, each a function of the context.

sample -> reachable -> collision_free -> score -> top_k is the standard chain behind
``PlanningContext.candidates()``; a planner may call the stages itself to make candidates its
own way. Gains: the exploration metric (UVC) scores frontier and bootstrap candidates, the
exploitation metric (OSAMCEP) fruit candidates; :func:`normalise_per_category` makes each
category's best 1. Nothing here chooses what to execute.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.planning import PlanningContext
from octosplat.core.types import Target, Viewpoint
from octosplat.planning.filtering import CollisionChecker, FilterStats
from octosplat.planning.sampling import (
    Workspace,
    bootstrap_viewpoints,
    exploitation_viewpoints,
    exploration_viewpoints,
    frontier_targets,
)

log = logging.getLogger(__name__)

EXPLORATION_KINDS = ("exploration", "bootstrap")


@dataclass
class Sampled:
    """What :func:`sample` produced.

    Attributes:
        viewpoints: wished camera poses (no joints yet): fruit, frontier, then bootstrap ones.
        frontiers: the frontier targets sampled around (exploration ``target_id`` indexes it).
    """

    viewpoints: list[Viewpoint]
    frontiers: list[Target]


def sample(ctx: PlanningContext) -> Sampled:
    """Sphere viewpoints around the fruit targets and the frontiers within the arm's workspace,
    and the row-prior bootstrap viewpoints (``sampler.bootstrap``), in the world frame."""
    config, robot = ctx.sampler, ctx.table.model.config
    workspace = Workspace(
        ctx.table.workspace_center(ctx.T_world_base), ctx.table.reach + robot.max_position_error
    )
    frontiers = frontier_targets(ctx.occupancy.frontiers(), config, workspace)
    sampled = exploitation_viewpoints(list(ctx.targets), config, workspace) + exploration_viewpoints(
        frontiers, config
    )
    if config.bootstrap:
        sampled += bootstrap_viewpoints(ctx.T_world_base, config, robot.base_height)
    return Sampled(sampled, frontiers)


def reachable(ctx: PlanningContext, viewpoints: Sequence[Viewpoint]) -> list[Viewpoint]:
    """The viewpoints projected onto reachable joint configurations (``joints`` set, the pose
    the arm reaches there), those beyond the table's tolerance dropped and near duplicates
    merged (:func:`merge_near_duplicates`); fruit targets left without any are logged."""
    config = ctx.sampler
    current_joints = ctx.current.joints
    out, pr = ctx.table.project_viewpoints(list(viewpoints), ctx.T_world_base, current_joints)
    out = merge_near_duplicates(out, pr.position_error[pr.ok], config.merge_distance, config.merge_angle_deg)
    fruit_of = np.array(
        [vp.target_id if vp.kind == "exploitation" else -1 for vp in viewpoints], dtype=np.int64
    )
    for i in np.unique(fruit_of[fruit_of >= 0]):
        mine = fruit_of == i
        if not pr.ok[mine].any():
            log.info(
                "target %d: no reachable viewpoint within tolerance (closest %.2f m, %.0f deg off)",
                i,
                float(pr.position_error[mine].min()),
                float(np.degrees(pr.angle_error[mine].min())),
            )
    return out


def collision_checker(ctx: PlanningContext) -> CollisionChecker:
    """Collision queries against the step's map, base pose and current arm configuration."""
    return CollisionChecker(
        ctx.occupancy, ctx.arm, ctx.T_world_base, ctx.current.joints, ctx.sampler.collision
    )


def collision_free(
    ctx: PlanningContext, viewpoints: Sequence[Viewpoint], checker: CollisionChecker | None = None
) -> tuple[list[Viewpoint], FilterStats]:
    """The viewpoints (with joints) the arm can be at and, with ``sampler.collision.check_path``,
    move to from ``ctx.current`` without touching an obstacle, and what was dropped.

    Args:
        ctx: the planning context.
        viewpoints: candidates with ``joints``; those without are dropped.
        checker: the collision queries to use (built from ``ctx`` when None).
    """
    checker = checker or collision_checker(ctx)
    return checker.filter(viewpoints, ctx.current.joints)


def score(
    ctx: PlanningContext,
    viewpoints: Sequence[Viewpoint],
    frontiers: Sequence[Target],
    timings: dict[str, float] | None = None,
) -> np.ndarray:
    """[N] raw gains, each category by its metric in ``ctx.gains`` (exploration against
    ``frontiers``, exploitation against ``ctx.targets``); ``timings[f"gains.{category}"]``
    gets the seconds of each metric.

    Raises:
        ValidationError: a category without a metric, or a metric returning the wrong shape.
    """
    timings = {} if timings is None else timings
    raw = np.zeros(len(viewpoints))
    explore = np.array([vp.kind in EXPLORATION_KINDS for vp in viewpoints], dtype=bool)
    fruit = list(ctx.targets)
    for mask, name, targets in ((explore, "exploration", frontiers), (~explore, "exploitation", fruit)):
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            continue
        if name not in ctx.gains:
            raise ValidationError(f"gains.{name}", "missing", "a GainMetric for every candidate category")
        t0 = time.perf_counter()
        values = np.asarray(
            ctx.gains[name].score(ctx.occupancy, [viewpoints[i] for i in idx], list(targets)),
            dtype=np.float64,
        )
        timings[f"gains.{name}"] = time.perf_counter() - t0
        if values.shape != (len(idx),):
            raise ValidationError(f"gains.{name}", f"scores of shape {values.shape}", f"[{len(idx)}]")
        raw[idx] = values
    return raw


def normalise_per_category(viewpoints: Sequence[Viewpoint], raw: np.ndarray) -> np.ndarray:
    """[N] gains divided by the best gain of their category (exploration incl. bootstrap, and
    exploitation), so each category's best is 1; non-finite or negative gains become 0."""
    raw = np.asarray(raw, dtype=np.float64)
    bad = ~np.isfinite(raw) | (raw < 0)
    if bad.any():
        log.warning("gains: %d non-finite or negative gains set to 0", int(bad.sum()))
    g = np.where(bad, 0.0, raw)
    explore = np.array([vp.kind in EXPLORATION_KINDS for vp in viewpoints], dtype=bool)
    out = np.zeros_like(g)
    for mask in (explore, ~explore):
        if mask.any() and g[mask].max() > 0:
            out[mask] = g[mask] / g[mask].max()
    return out


def best_indices(gains: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` highest ``gains``, best first (stable: the earlier wins a tie)."""
    return np.argsort(-np.asarray(gains, dtype=np.float64), kind="stable")[:k]


def top_k(viewpoints: Sequence[Viewpoint], k: int) -> list[Viewpoint]:
    """The ``k`` viewpoints of highest ``gain``, best first (stable: the earlier wins a tie)."""
    return [viewpoints[i] for i in best_indices(np.array([vp.gain for vp in viewpoints]), k)]


def merge_near_duplicates(
    viewpoints: Sequence[Viewpoint], errors: np.ndarray, distance: float, angle_deg: float
) -> list[Viewpoint]:
    """Keep one of each group of nearly equal viewpoints: the one closest to its wish.

    Projection onto the joint grid sends neighbouring candidates to the same or almost the same
    pose; scoring and planning them twice costs time and, with the ``sum`` utility, counts
    the same view twice. Viewpoints are visited by increasing projection error ``errors`` [N]
    and dropped when a kept one of the same category (exploration and bootstrap together; an
    exploitation viewpoint with the same target) lies within ``distance`` metres and
    ``angle_deg`` degrees of optical axis. Identical poses are always merged.
    """
    n = len(viewpoints)
    if n == 0:
        return []
    pos = np.stack([vp.position for vp in viewpoints])
    axis = np.stack([vp.direction for vp in viewpoints])
    group = [
        ("explore", -1) if vp.kind in EXPLORATION_KINDS else (vp.kind, vp.target_id) for vp in viewpoints
    ]
    _, group_id = np.unique(np.array([f"{k}/{t}" for k, t in group]), return_inverse=True)
    cos_tol = np.cos(np.deg2rad(angle_deg))
    kept: list[int] = []
    for i in np.argsort(errors, kind="stable"):
        if kept:
            k = np.asarray(kept)
            close = np.linalg.norm(pos[k] - pos[i], axis=1) <= distance + 1e-9
            close &= axis[k] @ axis[i] >= cos_tol - 1e-12
            close &= group_id[k] == group_id[i]
            if close.any():
                continue
        kept.append(int(i))
    return [viewpoints[i] for i in sorted(kept)]


__all__ = [
    "EXPLORATION_KINDS",
    "Sampled",
    "best_indices",
    "collision_checker",
    "collision_free",
    "merge_near_duplicates",
    "normalise_per_category",
    "reachable",
    "sample",
    "score",
    "top_k",
]
