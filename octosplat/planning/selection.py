"""One planning step: sampling -> reachability -> collision filter -> gains -> top K -> graph search.

Gains come from the GainMetric plugins passed in: the exploration metric (UVC) scores frontier
and bootstrap candidates, the exploitation metric (OSAMCEP) scores fruit candidates; each
category is normalised by its best gain before the top-K cut. :func:`plan_step` returns the
viewpoints to execute and the time spent in every stage; it moves nothing.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import UNKNOWN, GainMetric, OccupancyMap, Planner
from octosplat.core.types import CameraIntrinsics, Target, Viewpoint
from octosplat.planning.filtering import CollisionChecker
from octosplat.planning.graph import GraphPlanner
from octosplat.planning.sampling import (
    SamplerConfig,
    Workspace,
    bootstrap_viewpoints,
    exploitation_viewpoints,
    exploration_viewpoints,
    frontier_targets,
)
from octosplat.robot.reachability import ReachabilityTable

log = logging.getLogger(__name__)

EXPLORATION_KINDS = ("exploration", "bootstrap")
STAGES = ("sampling", "reachability", "collision", "gains", "graph")
_KEY_OFFSET = 1 << 20


@dataclass
class PlanStepResult:
    """What one planning step produced.

    Attributes:
        viewpoints: the viewpoints to execute, in order (at most ``k_exec``).
        candidates: the top-K scored candidates the graph was built from (normalised gains).
        frontiers: the frontier targets sampled around (exploration ``target_id`` indexes it).
        raw_gains: [K] gains of ``candidates`` before normalisation.
        timings: seconds spent per stage (:data:`STAGES`), in each gain metric
            (``gains.exploration``, ``gains.exploitation``) and in total.
        counts: candidates left after each stage (``reachable``: after merging near duplicates),
            what the filter dropped, and how many of the scored ones were exploration
            (incl. bootstrap) and exploitation candidates.
    """

    viewpoints: list[Viewpoint]
    candidates: list[Viewpoint]
    frontiers: list[Target]
    raw_gains: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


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


def top_k(viewpoints: Sequence[Viewpoint], k: int) -> list[Viewpoint]:
    """The ``k`` viewpoints of highest ``gain``, best first (stable: the earlier wins a tie)."""
    return [viewpoints[i] for i in _best_indices(np.array([vp.gain for vp in viewpoints]), k)]


def _best_indices(gains: np.ndarray, k: int) -> np.ndarray:
    return np.argsort(-np.asarray(gains, dtype=np.float64), kind="stable")[:k]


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


def ray_directions(intrinsics: CameraIntrinsics, nx: int, ny: int) -> np.ndarray:
    """[nx * ny, 3] unit camera-frame directions through an even grid of image points."""
    u = (np.arange(nx) + 0.5) * intrinsics.width / nx
    v = (np.arange(ny) + 0.5) * intrinsics.height / ny
    U, V = np.meshgrid(u, v)
    d = np.stack(
        [(U - intrinsics.cx) / intrinsics.fx, (V - intrinsics.cy) / intrinsics.fy, np.ones_like(U)], -1
    )
    d = d.reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def informative_voxels(
    occupancy: OccupancyMap,
    viewpoints: Sequence[Viewpoint],
    intrinsics: CameraIntrinsics,
    rays: tuple[int, int] = (8, 6),
    max_range: float = 1.0,
) -> list[np.ndarray]:
    """Per viewpoint, the int64 ids of the unknown voxels its rays cross before the first
    occupied voxel (a coarse ``rays`` grid over the image, up to ``max_range`` metres)."""
    if not viewpoints:
        return []
    d_cam = ray_directions(intrinsics, *rays)
    T = np.stack([np.asarray(vp.T_world_cam, dtype=np.float64) for vp in viewpoints])
    dirs = np.einsum("nij,rj->nri", T[:, :3, :3], d_cam).reshape(-1, 3)
    origins = np.repeat(T[:, :3, 3], len(d_cam), axis=0)
    runs = occupancy.cast(origins, dirs, max_range)
    res = float(occupancy.resolution)
    keys = np.floor(np.asarray(runs.centers) / res).astype(np.int64) + _KEY_OFFSET
    ids = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    unknown = np.asarray(runs.state) == UNKNOWN
    per_ray = len(d_cam)
    out = []
    for i in range(len(viewpoints)):
        lo, hi = runs.offsets[i * per_ray], runs.offsets[(i + 1) * per_ray]
        out.append(np.unique(ids[lo:hi][unknown[lo:hi]]))
    return out


def _score(
    occupancy: OccupancyMap,
    candidates: list[Viewpoint],
    gains: Mapping[str, GainMetric],
    fruit: Sequence[Target],
    frontiers: Sequence[Target],
    timings: dict[str, float],
) -> np.ndarray:
    """[N] raw gains, each category by its metric; ``timings[f"gains.{category}"]`` gets the seconds."""
    raw = np.zeros(len(candidates))
    explore = np.array([vp.kind in EXPLORATION_KINDS for vp in candidates], dtype=bool)
    for mask, name, targets in ((explore, "exploration", frontiers), (~explore, "exploitation", fruit)):
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            continue
        if name not in gains:
            raise ValidationError(f"gains.{name}", "missing", "a GainMetric for every candidate category")
        t0 = time.perf_counter()
        score = np.asarray(
            gains[name].score(occupancy, [candidates[i] for i in idx], list(targets)), dtype=np.float64
        )
        timings[f"gains.{name}"] = time.perf_counter() - t0
        if score.shape != (len(idx),):
            raise ValidationError(f"gains.{name}", f"scores of shape {score.shape}", f"[{len(idx)}]")
        raw[idx] = score
    return raw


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
    """Sample, project, filter, score and search; return what to execute next.

    Args:
        occupancy: the (low-resolution) occupancy map.
        table: the arm's reachable poses.
        planner: the planner (a :class:`GraphPlanner` also gets voxel sets and an edge check).
        gains: ``{"exploration": UVC, "exploitation": OSAMCEP}`` metrics.
        current: the current viewpoint (camera pose and joints).
        T_world_base: [4, 4] mobile-base pose for this step.
        config: the ``sampler:`` section.
        targets: fruit targets (from :mod:`octosplat.planning.targets`).
        intrinsics: the camera, for the ``union`` utility's voxel sets (null: 60 deg, 4:3).

    Returns:
        The :class:`PlanStepResult`; no viewpoints when nothing reachable and free is left.
    """
    config = config or SamplerConfig()
    timings: dict[str, float] = {}
    counts: dict[str, int] = {}
    t_start = t = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[stage] = now - t
        t = now

    # 1. sampling
    cfg_robot = table.model.config
    workspace = Workspace(table.workspace_center(T_world_base), table.reach + cfg_robot.max_position_error)
    targets = list(targets)
    frontiers = frontier_targets(occupancy.frontiers(), config, workspace)
    sampled = exploitation_viewpoints(targets, config, workspace) + exploration_viewpoints(frontiers, config)
    if config.bootstrap:
        sampled += bootstrap_viewpoints(T_world_base, config, cfg_robot.base_height)
    counts["sampled"] = len(sampled)
    lap("sampling")

    # 2. reachability
    reachable, pr = table.project_viewpoints(sampled, T_world_base, current.joints)
    reachable = merge_near_duplicates(
        reachable, pr.position_error[pr.ok], config.merge_distance, config.merge_angle_deg
    )
    fruit_of = np.array([vp.target_id if vp.kind == "exploitation" else -1 for vp in sampled], dtype=np.int64)
    for i in np.unique(fruit_of[fruit_of >= 0]):
        mine = fruit_of == i
        if not pr.ok[mine].any():
            log.info(
                "target %d: no reachable viewpoint within tolerance (closest %.2f m, %.0f deg off)",
                i,
                float(pr.position_error[mine].min()),
                float(np.degrees(pr.angle_error[mine].min())),
            )
    counts["reachable"] = len(reachable)
    lap("reachability")

    # 3. collision filter
    checker = CollisionChecker(occupancy, table.model, T_world_base, current.joints, config.collision)
    free, stats = checker.filter(reachable, current.joints)
    counts["collision_free"] = len(free)
    counts["exploration"] = sum(vp.kind in EXPLORATION_KINDS for vp in free)
    counts["exploitation"] = len(free) - counts["exploration"]
    counts["dropped_pose"], counts["dropped_path"] = stats.dropped_pose, stats.dropped_path
    lap("collision")

    # 4. gains, normalised per category, top K
    raw = _score(occupancy, free, gains, targets, frontiers, timings) if free else np.zeros(0)
    norm = normalise_per_category(free, raw)
    for vp, g in zip(free, norm):
        vp.gain = float(g)
    order = _best_indices(norm, config.top_k)
    best = [free[i] for i in order]
    counts["top_k"] = len(best)
    lap("gains")

    # 5. graph search
    if isinstance(planner, GraphPlanner):
        voxels = None
        if planner.config.utility == "union":
            camera = intrinsics or CameraIntrinsics.from_fov(640, 480, 60.0)
            voxels = informative_voxels(occupancy, best, camera)
        edge_ok = None
        if config.collision.check_path:
            edge_ok = lambda qa, qb: ~checker.segments_collide(qa, qb)  # noqa: E731
        chosen = planner.plan(best, current, voxels=voxels, edge_ok=edge_ok)
    else:
        chosen = planner.plan(best, current)
    counts["executed"] = len(chosen)
    lap("graph")
    timings["total"] = time.perf_counter() - t_start
    return PlanStepResult(chosen, best, frontiers, raw[order], timings, counts)


__all__ = [
    "STAGES",
    "PlanStepResult",
    "merge_near_duplicates",
    "informative_voxels",
    "normalise_per_category",
    "plan_step",
    "top_k",
]
