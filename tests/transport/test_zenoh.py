"""Zenoh transport over real Zenoh sessions on loopback: frames in, joint goals out."""

import socket
import threading
import time

import numpy as np
import pytest

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.transport.zenoh_transport import ZenohTransport, decode_joint_goal

zenoh = pytest.importorskip("zenoh")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(i: int, labels: bool = False) -> Frame:
    rng = np.random.default_rng(i)
    H, W = 24, 32
    kw = {}
    if labels:
        kw = dict(labels=rng.integers(0, 3, (H, W)), confidence=rng.random((H, W)).astype(np.float32))
    return Frame(
        rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 1.0, (H, W)).astype(np.float32),
        intrinsics=CameraIntrinsics(W, H, 30.0, 30.0, 16.0, 12.0),
        T_world_cam=look_at([0.1 * i, -0.5, 0.6], [0.1 * i, 0.0, 0.5]),
        timestamp=1.0 + 0.1 * i,
        **kw,
    )


@pytest.fixture
def pair():
    port = _free_port()
    robot = ZenohTransport(
        ZenohTransport.Config(listen=[f"tcp/127.0.0.1:{port}"], connect=[], expect_labels=True)
    )
    mapper = ZenohTransport(ZenohTransport.Config(connect=[f"tcp/127.0.0.1:{port}"], expect_labels=True))
    time.sleep(0.5)  # let the sessions connect and subscriptions propagate
    yield robot, mapper
    mapper.close()
    robot.close()


def test_frames_cross_zenoh_intact(pair):
    robot, mapper = pair
    sent = [_frame(i, labels=True) for i in range(3)]
    for f in sent:
        robot.publish_frame(f)
    got = [mapper.next_frame(timeout=5.0) for _ in sent]
    assert all(g is not None for g in got), mapper.stats
    for a, b in zip(sent, got):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_allclose(a.confidence, b.confidence)
        np.testing.assert_allclose(a.T_world_cam, b.T_world_cam, atol=1e-9)
        assert a.intrinsics == b.intrinsics and b.timestamp == pytest.approx(a.timestamp)


def test_joint_goals_reach_the_robot_side(pair):
    robot, mapper = pair
    received = []
    done = threading.Event()

    def on_goal(sample):
        received.append(decode_joint_goal(sample.payload.to_bytes()))
        done.set()

    sub = robot.session.declare_subscriber(robot.key("/octosplat/joint_goal"), on_goal)
    time.sleep(0.3)
    q = np.array([0.1, -0.2, 0.3, 0.0, 1.0, -1.5])
    mapper.send_joint_goal(q, [f"joint{i}" for i in range(1, 7)])
    assert done.wait(5.0)
    names, pos = received[0]
    assert names == [f"joint{i}" for i in range(1, 7)]
    np.testing.assert_allclose(pos, q)
    sub.undeclare()
    with pytest.raises(Exception, match="joint_goal"):
        mapper.send_joint_goal(np.array([np.nan] * 6), [f"j{i}" for i in range(6)])


def test_corrupt_messages_are_counted_not_fatal(pair):
    robot, mapper = pair
    robot.session.put(mapper.key("/camera/color/image_raw"), b"\x00\x01\x00\x00garbage")
    robot.session.put(mapper.key("/camera/depth/image_raw"), b"xx")
    robot.publish_frame(_frame(7, labels=True))
    got = mapper.next_frame(timeout=5.0)
    assert got is not None
    deadline = time.time() + 2
    while mapper.stats["corrupt depth"] < 1 and time.time() < deadline:
        time.sleep(0.05)
    assert mapper.stats["corrupt color"] == 1 and mapper.stats["corrupt depth"] == 1


def test_bridge_key_mapping():
    t = ZenohTransport.__new__(ZenohTransport)
    t.config = ZenohTransport.Config(namespace="/robot1")
    assert t.key("/camera/color/image_raw") == "robot1/camera/color/image_raw"
    t.config = ZenohTransport.Config()
    assert t.key("/tf") == "tf"
