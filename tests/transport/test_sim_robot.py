"""The simulated robot on real Zenoh sessions: one frame per reached goal, refused goals, base
goals, no ground truth on the wire, clean exit on SIGTERM; the products' messages and the
upstream segmenter."""

import json
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from octosplat.config import load_config
from octosplat.core.errors import ValidationError
from octosplat.core.geometry import planar_pose
from octosplat.core.types import CameraIntrinsics, Frame

zenoh = pytest.importorskip("zenoh")

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
NAMES = [f"joint{i}" for i in range(1, 7)]
Q = np.array([0.0, 0.3, 0.9, 0.0, 0.6, 0.0])  # within the Lite 6 limits


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def wired():
    """A SimRobot serving on a thread, and a mapper-side ZenohTransport connected to it."""
    from octosplat.robot.sim_robot import SimRobot
    from octosplat.transport.zenoh_transport import ZenohTransport

    cfg = load_config(SMOKE, ["camera.width=48", "camera.height=36"])
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    robot = SimRobot(cfg, listen=[endpoint])
    stop = threading.Event()
    server = threading.Thread(target=robot.serve, args=(stop,), kwargs={"exit_on_done": False}, daemon=True)
    server.start()
    mapper = ZenohTransport(ZenohTransport.Config(connect=[endpoint], expect_labels=True, match_timeout=10))
    leaked: list[str] = []
    spy = mapper.session.declare_subscriber(
        "octosplat/ground_truth/**", lambda s: leaked.append(str(s.key_expr))
    )
    yield robot, mapper, leaked
    stop.set()
    server.join(5)
    spy.undeclare()
    mapper.close()
    robot.close()


def test_each_reached_goal_gives_one_segmented_frame_at_the_fk_pose(wired):
    robot, mapper, leaked = wired
    base = planar_pose(1.0, -0.75, 0.35, 0.0)
    mapper.send_base_goal(base)
    mapper.send_joint_goal(Q, NAMES)
    frame = mapper.next_frame(timeout=30.0)
    assert frame is not None, mapper.stats
    np.testing.assert_allclose(frame.T_world_cam, robot.arm.camera_pose_world(Q, base)[0], atol=1e-9)
    assert frame.labels is not None and frame.confidence is not None
    assert frame.rgb.shape == (36, 48, 3) and frame.ground_truth is None
    assert mapper.next_frame(timeout=1.0) is None  # exactly one frame per goal
    # joint names in another order mean the same configuration
    mapper.send_joint_goal(Q[::-1], NAMES[::-1])
    again = mapper.next_frame(timeout=30.0)
    assert again is not None
    np.testing.assert_allclose(again.T_world_cam, frame.T_world_cam, atol=1e-9)
    assert leaked == []


def test_goals_out_of_limits_or_for_other_joints_are_refused(wired):
    robot, mapper, _ = wired
    before = robot.refused
    mapper.send_joint_goal(np.array([0.0, 0.0, 0.0, 0.0, 9.0, 0.0]), NAMES)
    mapper.send_joint_goal(Q, [f"j{i}" for i in range(6)])
    assert mapper.next_frame(timeout=2.0) is None
    deadline = time.time() + 5
    while robot.refused < before + 2 and time.time() < deadline:
        time.sleep(0.05)
    assert robot.refused == before + 2


def test_the_robot_exits_on_sigterm_and_releases_its_port():
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "octosplat", "sim-robot", str(SMOKE), "--listen", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        assert ready and "sim-robot ready" in proc.stdout.readline()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert "0 frame(s) published" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # nothing holds the port any more


def test_a_live_scene_config_is_refused():
    from octosplat.robot.sim_robot import SimRobot

    with pytest.raises(ValidationError, match="scene.type"):
        SimRobot(load_config(ROOT / "configs" / "smoke_wire.yaml"))


def test_point_cloud_and_fruit_table_messages_round_trip():
    from octosplat.transport.products import (
        cdr,
        decode_point_cloud2,
        decode_string,
        fruit_table_json,
        point_cloud2_msg,
        string_msg,
    )

    pts = np.random.default_rng(0).uniform(-1, 2, (50, 3))
    back = decode_point_cloud2(cdr(point_cloud2_msg(pts, 123, "world")))
    np.testing.assert_allclose(back, pts.astype(np.float32), atol=0)
    assert decode_point_cloud2(cdr(point_cloud2_msg(np.zeros((0, 3)), 0, "world"))).shape == (0, 3)
    with pytest.raises(ValidationError, match="points"):
        point_cloud2_msg(np.full((2, 3), np.nan), 0, "world")
    table = json.loads(
        decode_string(cdr(string_msg(fruit_table_json([{"fruit_id": np.int64(0), "v": 1.5}]))))
    )
    assert table == {"count": 1, "fruits": [{"fruit_id": 0, "v": 1.5}]}


def test_upstream_segmenter_passes_labels_on_and_refuses_unsegmented_frames():
    from octosplat.transport.upstream import UpstreamSegmenter

    H, W = 4, 5
    frame = Frame(
        rgb=np.zeros((H, W, 3), np.uint8),
        depth=np.ones((H, W), np.float32),
        intrinsics=CameraIntrinsics(W, H, 5.0, 5.0, 2.5, 2.0),
        T_world_cam=np.eye(4),
    )
    seg = UpstreamSegmenter(UpstreamSegmenter.Config())
    with pytest.raises(ValidationError, match="frame.labels"):
        seg.segment(frame)
    labels = np.arange(H * W).reshape(H, W) % 3
    out = seg.segment(frame.with_segmentation(labels, np.full((H, W), 0.5, np.float32)))
    np.testing.assert_array_equal(out.labels, labels)
    assert out.labels.dtype == np.int64 and out.confidence.dtype == np.float32


def test_the_robot_takes_the_pipelines_tls_settings(tmp_path):
    """The robot's side of the link uses transport.tls / transport.auth: a missing certificate is
    named before any port is opened."""
    from octosplat.robot.sim_robot import SimRobot

    missing = tmp_path / "robot.pem"
    (tmp_path / "ca.pem").write_text("-----BEGIN CERTIFICATE-----\n")
    cfg = load_config(
        SMOKE,
        [
            "camera.width=48",
            "camera.height=36",
            "transport.type=zenoh",
            "transport.connect=[tls/127.0.0.1:7447]",
            f"transport.tls.root_ca_certificate={tmp_path / 'ca.pem'}",
            f"transport.tls.listen_certificate={missing}",
            f"transport.tls.listen_private_key={tmp_path / 'robot.key'}",
        ],
    )
    with pytest.raises(ValidationError, match=r"transport\.tls\.listen_certificate.*robot\.pem"):
        SimRobot(cfg, listen=[f"tls/127.0.0.1:{_free_port()}"])
