"""ROS 2 message codecs (images, camera info, poses) and the offline TF tree."""

from __future__ import annotations

import numpy as np
import pytest

from octosplat.core.geometry import invert, look_at
from octosplat.core.types import CameraIntrinsics
from octosplat.io.ros_messages import (
    MessageError,
    camera_info_msg,
    decode_camera_info,
    decode_color,
    decode_confidence,
    decode_depth,
    decode_labels,
    decode_pose,
    image_msg,
    matrix_to_quaternion,
    peek_header_stamp,
    pose_stamped_msg,
    quaternion_to_matrix,
    typestore,
)
from octosplat.io.tf_tree import TfTree


def _raw_image(H: int, W: int, encoding: str, step: int, data: bytes, big: bool = False):
    ts = typestore()
    msg = image_msg(np.zeros((1, 1, 3), np.uint8), "rgb8", 0, "cam")
    return ts.types["sensor_msgs/msg/Image"](
        header=msg.header,
        height=H,
        width=W,
        encoding=encoding,
        is_bigendian=int(big),
        step=step,
        data=np.frombuffer(data, np.uint8),
    )


def test_padded_rows_and_big_endian_depth_decode() -> None:
    mm = np.array([[1000, 0, 65535], [1, 2, 3]], dtype=">u2")
    rows = [r.tobytes() + b"\xee\xee" for r in mm]  # 2 padding bytes per row
    msg = _raw_image(2, 3, "16UC1", 8, b"".join(rows), big=True)
    d = decode_depth(msg)
    assert d.dtype == np.float32 and np.allclose(d, mm.astype(float) / 1000.0)
    with pytest.raises(MessageError, match="depth.data"):
        decode_depth(_raw_image(2, 3, "16UC1", 8, b"".join(rows)[:-1]))
    with pytest.raises(MessageError, match="depth.step"):
        decode_depth(_raw_image(2, 3, "16UC1", 4, b"".join(rows)))


def test_colour_encodings() -> None:
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    assert np.array_equal(decode_color(image_msg(rgb, "rgb8", 0, "c")), rgb)
    assert np.array_equal(decode_color(image_msg(rgb[..., ::-1], "bgr8", 0, "c")), rgb)
    bgra = np.concatenate([rgb[..., ::-1], np.full((2, 3, 1), 255, np.uint8)], axis=2)
    assert np.array_equal(decode_color(image_msg(bgra, "bgra8", 0, "c")), rgb)
    gray = decode_color(image_msg(rgb[..., 0], "mono8", 0, "c"))
    assert gray.shape == (2, 3, 3) and np.array_equal(gray[..., 2], rgb[..., 0])
    with pytest.raises(MessageError, match="color.encoding"):
        decode_color(image_msg(np.zeros((2, 3), np.float32), "32FC1", 0, "c"))
    with pytest.raises(MessageError, match="image.encoding|color.encoding"):
        decode_color(_raw_image(2, 3, "yuv422", 6, bytes(12)))


def test_labels_and_confidence() -> None:
    lab = np.array([[0, 1], [2, 1]])
    assert np.array_equal(decode_labels(image_msg(lab.astype(np.uint8), "mono8", 0, "c")), lab)
    assert decode_labels(image_msg(lab.astype(np.int32), "32SC1", 0, "c")).dtype == np.int64
    conf8 = np.array([[0, 255], [51, 102]], np.uint8)
    assert np.allclose(decode_confidence(image_msg(conf8, "mono8", 0, "c")), conf8 / 255.0)


def test_camera_info_half_pixel_convention_round_trip() -> None:
    K = CameraIntrinsics(640, 480, 381.36, 381.36, 320.0, 240.0)
    msg = camera_info_msg(K, 5, "cam")
    assert msg.k[2] == 319.5 and msg.k[5] == 239.5 and msg.p[2] == 319.5  # OpenCV: centres at integers
    assert decode_camera_info(msg) == K
    ts = typestore()
    binned = ts.types["sensor_msgs/msg/CameraInfo"](**{**msg.__dict__, "binning_x": 2})
    with pytest.raises(MessageError, match="binning"):
        decode_camera_info(binned)


def test_pose_quaternion_round_trip_and_stamp_peek() -> None:
    T = look_at([0.3, -0.5, 0.4], [0.0, 0.1, 0.2])
    msg = pose_stamped_msg(T, 1_234_567_890_123, "world")
    raw = typestore().serialize_cdr(msg, msg.__msgtype__)
    assert peek_header_stamp(raw) == 1_234_567_890_123
    assert np.allclose(decode_pose(msg.pose), T, atol=1e-12)
    q = matrix_to_quaternion(T[:3, :3])
    assert q[3] >= 0 and np.allclose(quaternion_to_matrix(q * 3.0), T[:3, :3])  # unnormalised is fine
    with pytest.raises(MessageError, match="orientation"):
        quaternion_to_matrix([0, 0, 0, 0])
    with pytest.raises(MessageError, match="header"):
        peek_header_stamp(b"\x00\x01\x00")


def _T(x: float, yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[0, 3] = x
    return T


def test_tf_tree_composes_inverts_and_interpolates() -> None:
    tree = TfTree(tolerance=0.01, max_gap=1.0)
    tree.add("odom", "base", _T(0.0, 0.0), 0)
    tree.add("odom", "base", _T(1.0, np.pi / 2), 1_000_000_000)
    tree.add("base", "cam", _T(0.1), 0, static=True)
    mid = tree.lookup("odom", "cam", 500_000_000)
    expected = _T(0.5, np.pi / 4) @ _T(0.1)
    assert np.allclose(mid, expected, atol=1e-9)  # translation lerp, rotation slerp
    assert np.allclose(tree.lookup("cam", "odom", 0), invert(_T(0.1)), atol=1e-12)  # traversed backwards
    assert tree.lookup("odom", "cam", 3_000_000_000) is None  # past the last sample
    assert tree.lookup("odom", "nowhere", 0) is None
    assert np.allclose(tree.lookup("/odom", "odom", 0), np.eye(4))
    sparse = TfTree(tolerance=0.01, max_gap=0.1)
    sparse.add("a", "b", _T(0.0), 0)
    sparse.add("a", "b", _T(1.0), 1_000_000_000)
    assert sparse.lookup("a", "b", 500_000_000) is None  # gap too large to interpolate
    assert np.allclose(sparse.lookup("a", "b", 5_000_000), _T(0.0))  # nearest within tolerance
