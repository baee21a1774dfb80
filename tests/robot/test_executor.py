"""The joint-goal executor against a transport that streams frames from a simulated moving arm."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Sequence
from typing import ClassVar, Literal

import numpy as np
import pytest

from octosplat.core.errors import PluginError
from octosplat.core.interfaces import BuildContext, PluginConfig, Transport
from octosplat.core.types import CameraIntrinsics, Frame, Viewpoint
from octosplat.plugins import get_registry
from octosplat.robot.executor import TransportExecutor
from octosplat.robot.model import ArmModel

K = CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)


class MovingArmTransport(Transport):
    """Streams a frame every ``period`` s from an arm that moves a fraction of the way per frame."""

    name: ClassVar[str] = "moving_arm"

    class Config(PluginConfig):
        type: Literal["moving_arm"] = "moving_arm"

    def __init__(
        self, arm: ArmModel, step: float = 0.34, period: float = 0.005, refuse: bool = False
    ) -> None:
        super().__init__(self.Config())
        self.arm, self.step, self.period, self.refuse = arm, step, period, refuse
        self.q = np.zeros(6)
        self.goal = np.zeros(6)
        self.sent: list[tuple[np.ndarray, list[str]]] = []
        self._stop = threading.Event()

    def frames(self) -> Iterator[Frame]:
        n = 0
        while not self._stop.is_set():
            time.sleep(self.period)
            self.q = self.q + self.step * (self.goal - self.q)
            if np.abs(self.goal - self.q).max() < 1e-4:
                self.q = self.goal.copy()
            T = self.arm.camera_pose_world(self.q, np.eye(4))[0]
            n += 1
            yield Frame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), K, T, frame_id=n)

    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str]) -> None:
        if self.refuse:
            raise RuntimeError("controller not ready")
        self.sent.append((np.array(joints), list(names)))
        self.goal = np.array(joints, dtype=np.float64)

    def close(self) -> None:
        self._stop.set()


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel()


def _viewpoint(arm: ArmModel, q: np.ndarray) -> Viewpoint:
    return Viewpoint(arm.camera_pose_world(q, np.eye(4))[0], joints=q, T_world_base=np.eye(4))


def test_registered_as_transport_executor():
    assert get_registry().get("executor", "transport") is TransportExecutor


def test_returns_the_first_frame_taken_at_the_goal(arm):
    with MovingArmTransport(arm) as transport:
        ex = TransportExecutor(TransportExecutor.Config(), BuildContext(transport=transport))
        goal = np.array([0.4, 0.3, 1.2, 0.1, -0.5, 0.2])
        vp = _viewpoint(arm, goal)
        frame = ex.execute(vp)
        assert frame is not None
        assert np.linalg.norm(frame.camera_center - vp.position) <= ex.config.position_tolerance
        assert frame.frame_id > 1  # intermediate frames on the way were skipped
        joints, names = transport.sent[-1]
        np.testing.assert_allclose(joints, goal)
        assert names == ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6"]
        second = ex.execute(_viewpoint(arm, np.zeros(6)))  # a later goal gets a later frame
        assert second is not None and second.frame_id > frame.frame_id
        assert ex.failures == 0


def test_timeout_when_the_arm_never_arrives(arm):
    with MovingArmTransport(arm, step=0.0) as transport:
        cfg = TransportExecutor.Config(timeout_s=0.2)
        ex = TransportExecutor(cfg, transport=transport)
        t0 = time.monotonic()
        assert ex.execute(_viewpoint(arm, np.array([1.0, 0.5, 1.0, 0.0, 0.0, 0.0]))) is None
        assert 0.15 < time.monotonic() - t0 < 2.0
        assert ex.failures == 1


def test_refused_goal_and_missing_joints_are_failures(arm):
    with MovingArmTransport(arm, refuse=True) as transport:
        ex = TransportExecutor(TransportExecutor.Config(timeout_s=0.2), transport=transport)
        assert ex.execute(_viewpoint(arm, np.zeros(6))) is None
        vp = _viewpoint(arm, np.zeros(6))
        vp.joints = None
        assert ex.execute(vp) is None
        vp.joints = np.array([0, 0, np.nan, 0, 0, 0])
        assert ex.execute(vp) is None
        assert ex.failures == 3


def test_needs_a_transport():
    with pytest.raises(PluginError, match="transport"):
        TransportExecutor(TransportExecutor.Config(), BuildContext())


def test_with_the_in_process_transport(arm):
    registry = get_registry()
    cls = registry.get("transport", "inprocess")
    with cls(cls.Config()) as transport:

        def arrive(q, names):  # the arm reaches the goal and the camera publishes a frame there
            T = arm.camera_pose_world(q, np.eye(4))[0]
            transport.put_frame(Frame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), K, T))

        transport.on_goal = arrive
        ex = registry.get("executor", "transport")(
            TransportExecutor.Config(timeout_s=5.0), BuildContext(transport=transport)
        )
        for goal in (np.array([0.3, 0.2, 1.4, 0.0, -0.6, 0.1]), np.zeros(6)):
            vp = _viewpoint(arm, goal)
            frame = ex.execute(vp)
            assert frame is not None
            np.testing.assert_allclose(frame.T_world_cam, vp.T_world_cam, atol=1e-9)
            np.testing.assert_allclose(transport.goals[-1][0], goal)
