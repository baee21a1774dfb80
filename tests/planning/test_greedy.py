"""The greedy next-best-view planner on hand-made planning contexts."""

from __future__ import annotations

import numpy as np

from octosplat.core.planning import PlanningContext
from octosplat.core.types import Viewpoint
from octosplat.planning.greedy import GreedyPlanner, GreedyPlannerConfig
from octosplat.plugins import get_registry


def _vp(x: float, gain: float) -> Viewpoint:
    T = np.eye(4)
    T[0, 3] = x
    return Viewpoint(T, kind="exploration", joints=np.array([x, 0, 0, 0, 0, 0], dtype=np.float64), gain=gain)


def _ctx(candidates, blocked=()) -> tuple[PlanningContext, list[int]]:
    """A context whose motion check rejects the joint-1 pairs in ``blocked`` (either way)."""
    calls = []

    def edge_ok(a, b):
        qa = np.asarray(a.joints if isinstance(a, Viewpoint) else a)
        qb = np.asarray(b.joints if isinstance(b, Viewpoint) else b)
        single = qa.ndim == 1 and qb.ndim == 1
        qa, qb = np.broadcast_arrays(np.atleast_2d(qa), np.atleast_2d(qb))
        calls.append(len(qb))
        ok = np.array([{round(x, 6), round(y, 6)} not in blocked_sets for x, y in zip(qa[:, 0], qb[:, 0])])
        return bool(ok[0]) if single else ok

    blocked_sets = [set(p) for p in blocked]
    ctx = PlanningContext(
        occupancy=None,
        current=Viewpoint(np.eye(4), kind="current", joints=np.zeros(6)),
        T_world_base=np.eye(4),
        targets=[],
        arm=None,
        table=None,
        gains={},
        sampler=None,
        intrinsics=None,
        candidates=lambda: list(candidates),
        voxels=lambda vps: [np.zeros(0, np.int64) for _ in vps],
        edge_ok=edge_ok,
    )
    return ctx, calls


def test_registered_as_greedy_planner():
    cls = get_registry().get("planner", "greedy")
    assert cls is GreedyPlanner and cls.Config().k_exec == 1


def test_the_single_best_view_by_gain():
    cands = [_vp(1, 0.3), _vp(2, 0.9), _vp(3, 0.9), _vp(4, 0.5)]
    ctx, calls = _ctx(cands)
    assert GreedyPlanner().plan(ctx) == [cands[1]]  # ties go to the earlier candidate
    assert calls == [1]  # one motion checked: the chosen one


def test_a_blocked_best_view_gives_way_to_the_next():
    cands = [_vp(1, 0.3), _vp(2, 0.9), _vp(4, 0.5)]
    ctx, _ = _ctx(cands, blocked=[(0, 2)])
    assert GreedyPlanner().plan(ctx) == [cands[2]]


def test_chained_views_are_each_reachable_from_the_previous():
    cands = [_vp(1, 1.0), _vp(2, 0.8), _vp(3, 0.6), _vp(4, 0.4)]
    ctx, _ = _ctx(cands, blocked=[(1, 2)])
    plan = GreedyPlanner(GreedyPlannerConfig(k_exec=3)).plan(ctx)
    assert plan == [cands[0], cands[2], cands[1]]  # 1 -> 2 is blocked; 3 -> 2 is not


def test_nothing_worth_a_motion_gives_an_empty_plan():
    ctx, _ = _ctx([_vp(1, 0.0), _vp(2, 0.0)])
    assert GreedyPlanner().plan(ctx) == []
    ctx, _ = _ctx([_vp(1, 0.5)], blocked=[(0, 1)])
    assert GreedyPlanner().plan(ctx) == []
