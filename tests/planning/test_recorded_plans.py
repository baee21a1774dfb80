"""The graph planner's plans on recorded planning inputs are those recorded with them.

``fixtures/graph_plans.ckpt`` holds the inputs of the three planning steps of a smoke run
(``configs/smoke.yaml``, 12 viewpoints, ``robot.grid`` [24, 17, 17, 12, 13]): the occupancy
map's state, fruit targets, current viewpoint, base pose, sampler and planner config, camera,
and what the planning step returned for them (the ``sum`` plan, the top-K candidates with
their gains, and the ``union`` plan for the same inputs), written by the planning code from
before planners were handed a planning context.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from octosplat.core.interfaces import BuildContext
from octosplat.core.types import CameraIntrinsics, Target, Viewpoint
from octosplat.io.checkpoint import load_checkpoint
from octosplat.planning.sampling import SamplerConfig
from octosplat.planning.selection import plan_step
from octosplat.plugins import get_registry
from octosplat.robot.config import RobotConfig
from octosplat.robot.model import ArmModel
from octosplat.robot.reachability import ReachabilityTable

FIXTURE = Path(__file__).parent / "fixtures" / "graph_plans.ckpt"


@pytest.fixture(scope="module")
def recorded():
    steps = load_checkpoint(FIXTURE)["steps"]
    assert all(s["robot"] == steps[0]["robot"] for s in steps)
    table = ReachabilityTable.build(ArmModel(_config(RobotConfig, steps[0]["robot"], unused={"executor"})))
    return steps, table


def _config(cls, recorded: dict, unused: set[str] = frozenset()):
    """``cls`` from the recorded values, leaving out sections planning does not read (the
    sampler's ``targets``: targets are recorded inputs; the robot's ``executor``)."""
    return cls(**{k: v for k, v in recorded.items() if k not in unused})


def _viewpoint(t: dict) -> Viewpoint:
    return Viewpoint(
        np.asarray(t["T_world_cam"]),
        kind=t["kind"],
        target_id=None if t["target_id"] < 0 else int(t["target_id"]),
        joints=None if t["joints"] is None else np.asarray(t["joints"]),
        gain=float(t["gain"]),
    )


def _occupancy(rec: dict):
    cls = get_registry().get("occupancy", rec["type"])
    config = cls.Config(**{k: v for k, v in rec["config"].items() if k in cls.Config.model_fields})
    occupancy = cls(config)
    occupancy.load_state_dict(rec["state"])
    return occupancy


def _replan(step: dict, table: ReachabilityTable, **planner_options):
    registry = get_registry()
    K = CameraIntrinsics(*step["intrinsics"])
    build = BuildContext(intrinsics=K)
    gains = {
        category: registry.get("gain", name)(registry.get("gain", name).Config(), build)
        for category, name in (("exploration", "uvc"), ("exploitation", "osamcep"))
    }
    cls = registry.get("planner", "graph")
    planner = cls(cls.Config(**{**step["planner"], **planner_options}), build)
    targets = [
        Target(np.asarray(t["centroid"]), np.asarray(t["extent"]), int(t["num_points"]), t["kind"])
        for t in step["targets"]
    ]
    current = _viewpoint(step["current"])
    current.T_world_base = np.asarray(step["T_world_base"])
    return plan_step(
        _occupancy(step["occupancy"]),
        table,
        planner,
        gains,
        current,
        np.asarray(step["T_world_base"]),
        _config(SamplerConfig, step["sampler"], unused={"targets"}),
        targets,
        K,
    )


def _assert_same(got: list[Viewpoint], want: list[dict], gains: bool = False) -> None:
    assert [(v.kind, v.target_id) for v in got] == [
        (w["kind"], None if w["target_id"] < 0 else w["target_id"]) for w in want
    ]
    for v, w in zip(got, want):
        np.testing.assert_array_equal(v.joints, w["joints"])
        np.testing.assert_allclose(v.T_world_cam, w["T_world_cam"], atol=1e-12)
        if gains:
            assert v.gain == pytest.approx(w["gain"], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_graph_plans_what_was_recorded(recorded, index):
    steps, table = recorded
    step = steps[index]
    result = _replan(step, table)
    _assert_same(result.candidates, step["candidates"], gains=True)
    _assert_same(result.viewpoints, step["chosen"])
    assert result.counts["cut"] == 0


def test_union_graph_plans_what_was_recorded(recorded):
    steps, table = recorded
    for step in steps:
        _assert_same(_replan(step, table, utility="union").viewpoints, step["chosen_union"])


def test_the_recording_covers_mapped_scenes(recorded):
    steps, _ = recorded
    assert len(steps) == 3
    assert [len(s["targets"]) > 0 for s in steps] == [False, True, True]
    kinds = {c["kind"] for s in steps for c in s["chosen"]}
    assert {"bootstrap", "exploration", "exploitation"} <= kinds
