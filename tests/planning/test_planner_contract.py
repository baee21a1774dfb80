"""The planner contract: any planner plans through the real planning step, and none crosses an obstacle.

A real occupancy map holds a small leaf patch exactly where the arm's camera passes halfway
between two views A and B (same reach, joint 1 at +1.2 and -1.2 rad); both views, and the
motions to them from the current configuration, are free. The third-party ``survey`` planner
(``tour_plugin.py``, registered through the planner hook) is asked to visit A then B.
"""

from __future__ import annotations

import logging
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.planning import PlanningContext
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass, Viewpoint
from octosplat.planning.context import PlanningStep
from octosplat.planning.filtering import CollisionChecker
from octosplat.planning.sampling import SamplerConfig
from octosplat.planning.selection import plan_step
from octosplat.plugins import PluginInfo, Registry, get_registry

T_BASE = np.eye(4)
CURRENT = np.array([0.0, -0.4, 1.9, 0.0, 1.2, 0.0])  # raised, camera above the patch
REACH = np.array([0.0, 0.6, 1.2, 0.0, 0.6, 0.0])  # reaching out low
A, B = REACH + [1.2, 0, 0, 0, 0, 0], REACH - [1.2, 0, 0, 0, 0, 0]
PATCH = np.array([0.33, 0.0, 0.21])  # the camera's position at (A + B) / 2, metres


def _map(registry, obstacle: bool):
    cls = registry.get("occupancy", "semantic_voxels")
    occupancy = cls(cls.Config(resolution=0.05))
    if obstacle:  # a 0.1 m leaf patch seen head-on from 0.4 m; nothing else is observed
        K = CameraIntrinsics.from_fov(64, 48, 60.0)
        depth = np.zeros((48, 64), np.float32)
        depth[17:31, 25:39] = 0.4
        frame = Frame(
            np.zeros((48, 64, 3), np.uint8),
            depth,
            K,
            look_at(PATCH + [0.4, 0.0, 0.0], PATCH),
            labels=np.full((48, 64), int(SemanticClass.LEAF), np.int64),
            confidence=np.ones((48, 64), np.float32),
        )
        occupancy.integrate(frame)
    return occupancy


def _current(table) -> Viewpoint:
    T = table.model.camera_pose_world(CURRENT, T_BASE)[0]
    return Viewpoint(T, kind="current", joints=CURRENT, T_world_base=T_BASE)


def _survey(registry, small_table, world, obstacle: bool, **options):
    gains = world[3]
    cls = registry.get("planner", "survey")
    planner = cls(cls.Config(views=[A.tolist(), B.tolist()], **options))
    occupancy = _map(registry, obstacle)
    result = plan_step(occupancy, small_table, planner, gains, _current(small_table), T_BASE, SamplerConfig())
    return result, occupancy


def _checker(occupancy, table) -> CollisionChecker:
    return CollisionChecker(occupancy, table.model, T_BASE, CURRENT, SamplerConfig().collision)


def test_the_patch_blocks_only_the_motion_between_the_views(registry, small_table):
    checker = _checker(_map(registry, obstacle=True), small_table)
    assert len(_map(registry, obstacle=True).occupied_points()) > 0
    assert not checker.configs_collide(np.stack([A, B])).any()
    assert not checker.segments_collide(CURRENT, np.stack([A, B])).any()
    assert checker.segments_collide(A, B[None]).all() and checker.segments_collide(B, A[None]).all()
    free = _checker(_map(registry, obstacle=False), small_table)
    assert not free.segments_collide(A, B[None]).any()


def test_a_third_party_planner_never_plans_through_the_obstacle(registry, small_table, world):
    result, occupancy = _survey(registry, small_table, world, obstacle=True)
    assert [vp.joints.tolist() for vp in result.viewpoints] == [A.tolist()]  # B is skipped
    assert result.counts["cut"] == 0
    checker = _checker(occupancy, small_table)
    q = np.stack([CURRENT] + [vp.joints for vp in result.viewpoints])
    assert not checker.segments_collide(q[:-1], q[1:]).any()
    assert result.candidates == [] and result.counts["executed"] == 1  # it made its own views


def test_without_the_obstacle_both_views_are_planned(registry, small_table, world):
    result, _ = _survey(registry, small_table, world, obstacle=False)
    assert [vp.joints.tolist() for vp in result.viewpoints] == [A.tolist(), B.tolist()]


def test_a_plan_that_ignores_edge_ok_is_cut_before_the_obstacle(registry, small_table, world, caplog):
    with caplog.at_level(logging.WARNING, logger="octosplat.planning"):
        result, _ = _survey(registry, small_table, world, obstacle=True, check_motions=False)
    assert [vp.joints.tolist() for vp in result.viewpoints] == [A.tolist()]
    assert result.counts["cut"] == 1 and result.counts["executed"] == 1
    assert "survey: the motion to plan entry 1 collides" in caplog.text


def test_edge_ok_takes_viewpoints_and_joint_arrays(registry, small_table, world):
    step = PlanningStep(_map(registry, True), small_table, world[3], _current(small_table), T_BASE)
    ctx = step.context
    assert isinstance(ctx, PlanningContext) and ctx.arm is small_table.model
    a = Viewpoint(np.eye(4), joints=A)
    assert ctx.edge_ok(ctx.current, a) is True
    assert ctx.edge_ok(A, B) is False
    np.testing.assert_array_equal(ctx.edge_ok(CURRENT, np.stack([A, B])), [True, True])
    np.testing.assert_array_equal(ctx.edge_ok(np.stack([A, B]), np.stack([B, A])), [False, False])
    with pytest.raises(ValidationError, match="edge_ok.b"):
        ctx.edge_ok(A, Viewpoint(np.eye(4)))
    with pytest.raises(ValidationError, match=r"edge_ok.a: got 'joints of shape \(5,\)'"):
        ctx.edge_ok(np.zeros(5), B)
    assert step.best is None  # nothing was sampled or scored for that


def test_without_path_checks_edge_ok_checks_the_goal_only(registry, small_table, world):
    config = SamplerConfig(collision={"check_path": False})
    step = PlanningStep(_map(registry, True), small_table, world[3], _current(small_table), T_BASE, config)
    assert step.context.edge_ok(A, B) is True
    inside = step.checker.configs_collide(np.stack([A, B]))
    assert not inside.any()


def _doc_block(first_line: str) -> str:
    text = (Path(__file__).parents[2] / "docs" / "writing-plugins.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if b.startswith(first_line)]
    assert len(blocks) == 1, first_line
    return blocks[0]


def test_the_documented_planner_plans_through_the_real_step(small_table, world, monkeypatch):
    """The planner and hook module of docs/writing-plugins.md, as written, in a fresh registry."""
    package, planner_module, hooks = (types.ModuleType(n) for n in ("my_octosplat_nbv", "planner", "plugin"))
    package.__path__ = []
    planner_module.__name__ = "my_octosplat_nbv.planner"
    monkeypatch.setitem(sys.modules, "my_octosplat_nbv", package)
    monkeypatch.setitem(sys.modules, "my_octosplat_nbv.planner", planner_module)
    exec(_doc_block("# my_octosplat_nbv/planner.py"), planner_module.__dict__)
    exec(_doc_block("# my_octosplat_nbv/plugin.py"), hooks.__dict__)
    reg = Registry()
    assert reg.add_plugin(hooks, PluginInfo("nbv", "my-octosplat-nbv", "0.1.0", "my_octosplat_nbv.plugin"))
    cls = reg.get("planner", "gain_per_metre")
    occupancy = _map(get_registry(), obstacle=True)
    current = _current(small_table)
    result = plan_step(occupancy, small_table, cls(cls.Config()), world[3], current, T_BASE, SamplerConfig())
    assert len(result.viewpoints) == 1 and result.counts["cut"] == 0
    travel = [max(np.linalg.norm(vp.position - current.position), 0.1) for vp in result.candidates]
    value = np.array([vp.gain for vp in result.candidates]) / travel
    assert result.viewpoints[0] is result.candidates[int(np.argmax(value))]
