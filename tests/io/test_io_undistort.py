"""Lens distortion in recorded CameraInfo: undistorted in bag replay, rejected on the live wire."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics
from octosplat.io.bag import BagFrameSource, BagTopics
from octosplat.io.ros_messages import (
    camera_info_msg,
    decode_camera_info,
    decode_camera_model,
    image_msg,
    pose_stamped_msg,
    typestore,
)
from octosplat.io.undistort import Distortion, Undistorter, distort, undistort_points
from octosplat.transport.assembly import FrameAssembler

H, W = 60, 80
K = CameraIntrinsics(W, H, 70.0, 72.0, 40.5, 29.5)
PLUMB = Distortion.from_camera_info("plumb_bob", np.array([-0.2, 0.05, 0.001, -0.002, 0.0]))
RATIONAL = Distortion.from_camera_info(
    "rational_polynomial", np.array([0.3, -0.1, 0.002, 0.001, 0.01, 0.5, -0.05, 0.02])
)


def _pattern(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth colour image as a function of normalised pinhole coordinates, [..., 3] in [0, 1]."""
    return np.stack([0.5 + 0.4 * np.sin(3 * x), 0.5 + 0.4 * np.cos(4 * y), 0.5 + 0.3 * x * y], axis=-1)


def _raw_image(dist: Distortion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw (distorted) pixels of the pattern via the inverse model; also the pinhole x, y per raw pixel."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x, y = undistort_points((u + 0.5 - K.cx) / K.fx, (v + 0.5 - K.cy) / K.fy, dist.coefficients)
    return _pattern(x, y), x, y


@pytest.mark.parametrize("dist", [PLUMB, RATIONAL])
def test_inverse_model_inverts_the_forward_model(dist: Distortion) -> None:
    x, y = np.meshgrid(np.linspace(-0.6, 0.6, 41), np.linspace(-0.45, 0.45, 31))
    xd, yd = distort(x, y, dist.coefficients)
    assert np.abs(xd - x).max() > 0.01  # the distortion is not negligible
    xu, yu = undistort_points(xd, yd, dist.coefficients)
    np.testing.assert_allclose(xu, x, atol=1e-6)
    np.testing.assert_allclose(yu, y, atol=1e-6)


@pytest.mark.parametrize("dist", [PLUMB, RATIONAL])
def test_undistorted_image_matches_the_pinhole_view(dist: Distortion) -> None:
    raw, _, _ = _raw_image(dist)
    und = Undistorter(K, dist)
    out = und.bilinear(raw)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    want = _pattern((u + 0.5 - K.cx) / K.fx, (v + 0.5 - K.cy) / K.fy)
    inside = und.inside
    assert inside.mean() > 0.8
    err = np.abs(out - want)[inside]
    assert err.max() < 0.01  # bilinear sampling of a smooth pattern
    # without undistortion the pinhole view is visibly off
    assert np.abs(raw - want)[inside].max() > 0.05
    assert np.all(out[~inside] == 0)


def test_nearest_resampling_keeps_values_and_marks_outside_invalid() -> None:
    raw_labels = np.arange(H * W, dtype=np.int64).reshape(H, W)  # every raw pixel unique
    und = Undistorter(K, PLUMB)
    out = und.nearest(raw_labels)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    xd, yd = distort((u + 0.5 - K.cx) / K.fx, (v + 0.5 - K.cy) / K.fy, PLUMB.coefficients)
    src_u, src_v = xd * K.fx + K.cx - 0.5, yd * K.fy + K.cy - 0.5  # raw pixel positions
    got_v, got_u = np.divmod(out, W)
    inside = und.inside
    assert np.abs(got_u - src_u)[inside].max() <= 0.5 + 1e-9
    assert np.abs(got_v - src_v)[inside].max() <= 0.5 + 1e-9
    depth = und.nearest(np.ones((H, W), np.float32))
    assert depth.dtype == np.float32 and np.all(depth[~inside] == 0) and np.all(depth[inside] == 1)
    with pytest.raises(ValidationError, match="depth"):
        und.nearest(np.ones((H - 1, W)), "depth")


def _info(model: str, d) -> object:
    msg = camera_info_msg(K, 1, "cam")
    msg.distortion_model = model
    msg.d = np.asarray(d, dtype=np.float64)
    return msg


def test_camera_info_distortion_is_read_or_rejected_by_name() -> None:
    assert decode_camera_model(camera_info_msg(K, 1, "cam"))[1] is None  # zeros: rectified
    k, d = decode_camera_model(_info("plumb_bob", [-0.2, 0.05, 0.001, -0.002, 0.0]))
    assert d == PLUMB and k == decode_camera_info(camera_info_msg(K, 1, "cam"))
    with pytest.raises(ValidationError, match=r"camera_info\.d.*equidistant"):
        decode_camera_model(_info("equidistant", [0.1, 0.0, 0.0, 0.0]))
    with pytest.raises(ValidationError, match=r"camera_info\.d.*-0\.2"):
        decode_camera_info(_info("plumb_bob", [-0.2, 0.05, 0.001, -0.002, 0.0]))  # the live wire


def _bag(path: Path, model: str, d) -> tuple[Path, list[np.ndarray]]:
    ts = typestore()
    w = Writer(path, version=9)
    w.open()
    conns: dict = {}
    t = BagTopics()

    def put(topic, msg, s):
        if topic not in conns:
            conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=ts)
        w.write(conns[topic], s, ts.serialize_cdr(msg, msg.__msgtype__))

    raw, _, _ = _raw_image(PLUMB)
    rgb = np.rint(raw * 255).astype(np.uint8)
    rgbs = []
    for i in range(2):
        s = int((100.0 + 0.25 * i) * 1e9)
        info = _info(model, d)
        info.header.stamp.sec, info.header.stamp.nanosec = divmod(s, 10**9)
        put(t.camera_info, info, s)
        put(t.pose, pose_stamped_msg(look_at([0.1 * i, -0.6, 0.4], [0, 0, 0.3]), s, "world"), s)
        put(t.color, image_msg(rgb, "rgb8", s, "cam"), s)
        put(t.depth, image_msg(np.full((H, W), 0.5, np.float32), "32FC1", s, "cam"), s)
        rgbs.append(rgb)
    w.close()
    return path, rgbs


def test_bag_replay_undistorts_plumb_bob_images(tmp_path: Path) -> None:
    bag, rgbs = _bag(tmp_path / "d", "plumb_bob", PLUMB.coefficients[:5])
    src = BagFrameSource(bag)
    out = list(src)
    assert len(out) == 2 and src.stats.notes["undistorted plumb_bob"] == 2
    und = Undistorter(K, PLUMB)
    np.testing.assert_array_equal(out[0].rgb, und.bilinear(rgbs[0]))
    assert out[0].intrinsics == K
    assert np.all(out[0].depth[~und.inside] == 0) and np.all(out[0].depth[und.inside] == 0.5)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    want = _pattern((u + 0.5 - K.cx) / K.fx, (v + 0.5 - K.cy) / K.fy) * 255
    assert np.abs(out[0].rgb.astype(float) - want)[und.inside].max() < 4  # uint8 rounding + bilinear


def test_bag_replay_skips_frames_of_an_unsupported_distortion(tmp_path: Path) -> None:
    bag, _ = _bag(tmp_path / "e", "equidistant", [0.1, 0.02, 0.0, 0.0])
    src = BagFrameSource(bag, intrinsics=K)  # the configured camera is no fallback for a rejected one
    assert list(src) == []
    assert src.stats.skipped["invalid camera_info.d"] == 2
    assert src.stats.skipped["camera_info rejected"] == 2


def test_live_assembly_rejects_distorted_camera_info() -> None:
    ts = typestore()
    asm = FrameAssembler(sync_tolerance=0.01)
    s = 5 * 10**9
    info = _info("plumb_bob", [-0.2, 0.05, 0.0, 0.0, 0.0])
    info.header.stamp.sec = 5
    msgs = {
        "camera_info": info,
        "pose": pose_stamped_msg(np.eye(4), s, "world"),
        "color": image_msg(np.zeros((H, W, 3), np.uint8), "rgb8", s, "cam"),
        "depth": image_msg(np.full((H, W), 0.5, np.float32), "32FC1", s, "cam"),
    }
    for role, msg in msgs.items():
        asm.add(role, bytes(ts.serialize_cdr(msg, msg.__msgtype__)))
    assert asm.next_frame(0.01) is None and asm.stats["invalid camera_info.d"] == 1
