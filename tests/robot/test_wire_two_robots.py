"""Two robots and two mappers on one Zenoh network on loopback: two ``octosplat sim-robot``s under
the namespaces ``robot1`` and ``robot2`` on either side of the greenhouse row, and an ``octosplat
run`` for each, all clients of one router. Each mapper maps only its own robot's frames and
sends goals only to its own robot."""

from __future__ import annotations

import json
import threading
from collections import Counter

import numpy as np
import pytest
from wire_procs import SMALL, free_port, metrics, start_mapper, start_robot

zenoh = pytest.importorskip("zenoh")

VIEWPOINTS = 2
DEADLINE_S = 300
SIDES = {"robot1": 0, "robot2": 3}  # smoke_wire.yaml waypoint 0 (y = -0.75), waypoint 3 (y = +0.75)


class _Router:
    """The network: a Zenoh router in the test process that also counts every goal on its way."""

    def __init__(self, port: int) -> None:
        zc = zenoh.Config()
        zc.insert_json5("mode", '"router"')
        zc.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        zc.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(zc)
        self.goals: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._subs = [
            self.session.declare_subscriber(key, self._count)
            for key in ("*/octosplat/joint_goal", "octosplat/joint_goal", "*/octosplat/base_goal")
        ]

    def _count(self, sample) -> None:
        with self._lock:
            self.goals[str(sample.key_expr)] += 1

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def two_missions(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("two")
    port = free_port()
    router = _Router(port)
    robots, mappers = {}, {}
    try:
        for ns, waypoint in SIDES.items():
            sets = [
                *SMALL,
                f"mission.viewpoints_per_waypoint={VIEWPOINTS}",
                f"mission.waypoints=[{waypoint}]",
            ]
            robots[ns] = start_robot(port, "--namespace", ns, overrides=sets, connect=True)
        for ns, waypoint in SIDES.items():
            mappers[ns] = start_mapper(
                tmp / ns,
                port,
                f"mission.viewpoints_per_waypoint={VIEWPOINTS}",
                f"mission.waypoints=[{waypoint}]",
                f"transport.namespace={ns}",
                "transport.mode=client",  # everything through the one router
            )
        rcs = {ns: p.wait(DEADLINE_S) for ns, p in mappers.items()}
        robot_rcs = {ns: p.wait(60) for ns, p in robots.items()}
    finally:
        for p in [*mappers.values(), *robots.values()]:
            p.kill()
        router.close()
    return {
        "rcs": rcs,
        "robot_rcs": robot_rcs,
        "mappers": mappers,
        "robots": robots,
        "tmp": tmp,
        "goals": router.goals,
    }


@pytest.mark.slow
def test_both_missions_finish_and_each_robot_serves_only_its_mapper(two_missions):
    for ns in SIDES:
        assert two_missions["rcs"][ns] == 0, two_missions["mappers"][ns].report()
        # each robot exits on its own mapper's 'done', after exactly its own mapper's goals
        assert two_missions["robot_rcs"][ns] == 0, two_missions["robots"][ns].report()
        assert (
            f"{VIEWPOINTS} frame(s) published, 0 message(s) refused" in two_missions["robots"][ns].out.text()
        )
    goals = two_missions["goals"]
    assert goals["robot1/octosplat/joint_goal"] == goals["robot2/octosplat/joint_goal"] == VIEWPOINTS
    assert goals["octosplat/joint_goal"] == 0  # nothing went out without a namespace
    assert goals["robot1/octosplat/base_goal"] == goals["robot2/octosplat/base_goal"] == 1


@pytest.mark.slow
def test_each_mapper_maps_only_its_robots_frames(two_missions):
    from octosplat.io.checkpoint import CheckpointDir, load_checkpoint

    for ns in SIDES:
        assert two_missions["rcs"][ns] == 0, two_missions["mappers"][ns].report()
    for ns, side in (("robot1", -1.0), ("robot2", 1.0)):
        out = two_missions["tmp"] / ns
        m = metrics(out)
        assert m["viewpoints"] == VIEWPOINTS
        t = m["transport"]
        # the other robot's frames would be complete frames here too: none arrived
        assert t["frames"] == VIEWPOINTS and t["rejected"] == 0 and t.get("duplicate_frames", 0) == 0
        state = load_checkpoint(CheckpointDir(out / "checkpoints").latest())
        path = np.asarray(state["loop"]["camera_path"], dtype=np.float64)
        assert path.shape == (VIEWPOINTS, 3)
        # every camera position it mapped from is on its own robot's side of the row (y = 0)
        assert np.all(side * path[:, 1] > 0.1), (ns, path)
