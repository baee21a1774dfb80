"""The transport executor when the robot goes away, comes back, or never reaches a goal: against a
transport that answers each goal with one frame at the goal's camera pose and whose link the test
cuts and restores."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator, Sequence
from typing import ClassVar, Literal

import numpy as np
import pytest

from octosplat.core.interfaces import BuildContext, PluginConfig, Transport
from octosplat.core.types import CameraIntrinsics, Frame, Viewpoint
from octosplat.robot.config import RobotConfig
from octosplat.robot.executor import RobotLostError, TransportExecutor
from octosplat.robot.model import ArmModel

K = CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)
Q = np.array([0.0, 0.3, 0.9, 0.0, 0.6, 0.0])


class LinkTransport(Transport):
    """One frame at the goal's pose per goal received while the link is up; ``drop_next`` loses
    the next goal on the way (the link goes down with it)."""

    name: ClassVar[str] = "link"

    class Config(PluginConfig):
        type: Literal["link"] = "link"

    def __init__(self, arm: ArmModel) -> None:
        super().__init__(self.Config())
        self.arm = arm
        self.up = True
        self.drop_next = False
        self.ignore = False
        self.goals: list[np.ndarray] = []
        self._out: queue.Queue[Frame | None] = queue.Queue()

    def robot_connected(self) -> bool:
        return self.up

    def frames(self) -> Iterator[Frame]:
        while (f := self._out.get()) is not None:
            yield f

    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str]) -> None:
        self.goals.append(np.array(joints))
        if self.drop_next:
            self.drop_next, self.up = False, False
            return
        if not self.ignore:
            T = self.arm.camera_pose_world(np.asarray(joints), np.eye(4))[0]
            self._out.put(Frame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), K, T))

    def close(self) -> None:
        self._out.put(None)


@pytest.fixture
def rig(tmp_path):
    arm = ArmModel(RobotConfig())
    transport = LinkTransport(arm)
    vp = Viewpoint(T_world_cam=arm.camera_pose_world(Q, np.eye(4))[0], joints=Q)
    yield arm, transport, vp, tmp_path
    transport.close()


def _executor(transport, tmp_path, **cfg) -> TransportExecutor:
    return TransportExecutor(
        TransportExecutor.Config(**cfg), BuildContext(out_dir=tmp_path), transport=transport
    )


def test_a_goal_lost_with_the_link_is_sent_again_when_the_robot_is_back(rig):
    _, transport, vp, tmp_path = rig
    ex = _executor(transport, tmp_path, timeout_s=20.0, robot_timeout_s=20.0)
    transport.drop_next = True
    threading.Timer(1.5, lambda: setattr(transport, "up", True)).start()  # down longer than GONE_S
    t0 = time.monotonic()
    frame = ex.execute(vp)
    assert frame is not None and time.monotonic() - t0 < 10  # not the goal timeout
    assert len(transport.goals) == 2 and ex.goals == 2 and ex.failures == 0
    assert ex.robot_losses == 1


def test_a_robot_away_before_the_goal_is_waited_for(rig, caplog):
    _, transport, vp, tmp_path = rig
    ex = _executor(transport, tmp_path, robot_timeout_s=20.0)
    transport.up = False
    threading.Timer(0.5, lambda: setattr(transport, "up", True)).start()
    with caplog.at_level("WARNING"):
        assert ex.execute(vp) is not None
    assert len(transport.goals) == 1  # nothing was sent while it was away
    assert "waiting for the robot" in caplog.text and "robot back after" in caplog.text


def test_a_robot_that_stays_away_raises_a_resumable_error_after_the_timeout(rig):
    _, transport, vp, tmp_path = rig
    ex = _executor(transport, tmp_path, robot_timeout_s=0.5)
    transport.up = False
    t0 = time.monotonic()
    with pytest.raises(RobotLostError, match=r"robot_timeout_s\).*octosplat run --resume") as e:
        ex.execute(vp)
    assert 0.5 <= time.monotonic() - t0 < 5
    assert str(tmp_path) in str(e.value) and "\n" not in str(e.value)
    assert transport.goals == []


def test_a_goal_never_reached_times_out_counted_and_the_next_one_goes_out(rig):
    _, transport, vp, tmp_path = rig
    ex = _executor(transport, tmp_path, timeout_s=0.5)
    transport.ignore = True
    assert ex.execute(vp) is None
    assert ex.timeouts == 1 and ex.failures == 1 and ex.robot_losses == 0
    transport.ignore = False
    assert ex.execute(vp) is not None and ex.timeouts == 1


def test_the_robot_timeout_is_validated():
    with pytest.raises(Exception, match="robot_timeout_s"):
        TransportExecutor.Config(robot_timeout_s=0)
