"""Frame pieces to and from standard ROS 2 messages (rosbags' Jazzy typestore, no rclpy needed).

Encodes images, camera intrinsics and camera poses as ``sensor_msgs/msg/Image``,
``sensor_msgs/msg/CameraInfo``, ``geometry_msgs/msg/PoseStamped`` and ``TransformStamped``, and
decodes them back, including encodings other tools write. It neither reads nor writes bags.

Conventions:
    * Image encodings follow ``sensor_msgs/image_encodings``: colour ``rgb8``, ``bgr8``,
      ``rgba8``, ``bgra8``, ``mono8`` and ``8UC3`` (OpenCV's BGR); depth ``32FC1`` / ``64FC1`` in
      metres or ``16UC1`` / ``mono16`` in millimetres (0 = no measurement, REP 118); labels
      ``mono8`` / ``8UC1`` / ``16UC1`` / ``32SC1``; confidence ``32FC1`` in [0, 1] or
      ``mono8`` scaled by 1/255. Rows may be padded (``step``) and multi-byte data big-endian.
    * The principal point differs by half a pixel: ROS ``CameraInfo.k`` (OpenCV) puts pixel
      centres at integer coordinates, OctoSplat at ``u + 0.5`` (see
      :class:`~octosplat.core.types.CameraIntrinsics`), so ``k[2] = cx - 0.5`` and
      ``k[5] = cy - 0.5``. Distortion is written as five zeros (``plumb_bob``): frames are
      rectified. Binning and a region of interest are not supported when reading.
    * Poses are ``T_world_cam`` with OpenCV camera axes, i.e. the pose of a ROS *optical*
      frame (REP 103: x right, y down, z forward); quaternions are (x, y, z, w).
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.types import CameraIntrinsics
from octosplat.io.undistort import Distortion

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

# name -> (numpy dtype char, channels)
ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "8UC3": ("u1", 3),
    "mono16": ("u2", 1),
    "16UC1": ("u2", 1),
    "32SC1": ("i4", 1),
    "32FC1": ("f4", 1),
    "64FC1": ("f8", 1),
}

R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation of a REP 103 optical frame (z forward, x right, y down) in its body frame (x forward,
y left, z up)."""

__all__ = [
    "CAMERA_INFO",
    "ENCODINGS",
    "IMAGE",
    "MessageError",
    "POSE_STAMPED",
    "R_BODY_OPTICAL",
    "TF_MESSAGE",
    "camera_info_msg",
    "decode_camera_info",
    "decode_camera_model",
    "decode_color",
    "decode_confidence",
    "decode_depth",
    "decode_image",
    "decode_labels",
    "decode_pose",
    "decode_transform",
    "image_msg",
    "matrix_to_quaternion",
    "peek_header_stamp",
    "pose_stamped_msg",
    "quaternion_to_matrix",
    "stamp_ns",
    "transform_stamped_msg",
    "typestore",
]


class MessageError(ValidationError):
    """A message could not be decoded into frame data."""


@functools.cache
def typestore() -> Any:
    """The ROS 2 Jazzy typestore of rosbags (cached)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _header(stamp: int, frame_id: str) -> Any:
    ts = typestore()
    sec, nsec = divmod(int(stamp), 1_000_000_000)
    Time = ts.types["builtin_interfaces/msg/Time"]
    return ts.types["std_msgs/msg/Header"](stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id)


def stamp_ns(header: Any) -> int:
    """Nanoseconds of a ``std_msgs/Header`` stamp."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def peek_header_stamp(raw: bytes | memoryview) -> int:
    """Header stamp (ns) of a CDR-serialised message whose first field is a ``std_msgs/Header``.

    Reads 12 bytes instead of deserialising the whole message (an image is megabytes).

    Raises:
        MessageError: when the buffer is too short or its encapsulation header is unknown.
    """
    b = bytes(raw[:12])
    if len(b) < 12 or b[0] != 0 or b[1] not in (0, 1):
        raise MessageError("message.header", f"{len(raw)} bytes starting {b[:4].hex()}", "a CDR message")
    sec, nsec = struct.unpack("<iI" if b[1] == 1 else ">iI", b[4:12])
    if nsec >= 1_000_000_000:
        raise MessageError("message.header.stamp.nanosec", nsec, "< 1e9")
    return sec * 1_000_000_000 + nsec


# ----------------------------------------------------------------------------- encode


def image_msg(array: np.ndarray, encoding: str, stamp: int, frame_id: str) -> Any:
    """A ``sensor_msgs/Image`` holding ``array`` ([H, W] or [H, W, C]) little-endian, unpadded.

    Raises:
        ValidationError: when the array's dtype or channel count does not fit ``encoding``.
    """
    if encoding not in ENCODINGS:
        raise ValidationError("image.encoding", encoding, f"one of {sorted(ENCODINGS)}")
    char, channels = ENCODINGS[encoding]
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] != channels:
        raise ValidationError("image.array", f"shape {a.shape}", f"[H, W, {channels}] for {encoding}")
    a = np.ascontiguousarray(a, dtype=np.dtype("<" + char) if char != "u1" else np.uint8)
    H, W = a.shape[:2]
    return typestore().types[IMAGE](
        header=_header(stamp, frame_id),
        height=H,
        width=W,
        encoding=encoding,
        is_bigendian=0,
        step=W * a.dtype.itemsize * channels,
        data=a.reshape(-1).view(np.uint8),
    )


def camera_info_msg(intrinsics: CameraIntrinsics, stamp: int, frame_id: str) -> Any:
    """A ``sensor_msgs/CameraInfo`` of a rectified pinhole camera (half-pixel shift applied)."""
    ts = typestore()
    k = intrinsics
    cx, cy = k.cx - 0.5, k.cy - 0.5
    K = np.array([k.fx, 0.0, cx, 0.0, k.fy, cy, 0.0, 0.0, 1.0])
    P = np.array([k.fx, 0.0, cx, 0.0, 0.0, k.fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]
    return ts.types[CAMERA_INFO](
        header=_header(stamp, frame_id),
        height=k.height,
        width=k.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=K,
        r=np.eye(3).reshape(-1),
        p=P,
        binning_x=0,
        binning_y=0,
        roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion of a rotation matrix [3, 3], with w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return -q if q[3] < 0 else q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] of an (x, y, z, w) quaternion (normalised first).

    Raises:
        MessageError: for a non-finite or zero quaternion.
    """
    q = np.asarray(q, dtype=np.float64)
    n = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or n < 1e-9:
        raise MessageError("pose.orientation", q.tolist(), "a non-zero finite quaternion")
    x, y, z, w = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_stamped_msg(T: np.ndarray, stamp: int, frame_id: str) -> Any:
    """A ``geometry_msgs/PoseStamped`` of the rigid transform ``T`` [4, 4] in ``frame_id``."""
    ts = typestore()
    T = np.asarray(T, dtype=np.float64)
    qx, qy, qz, qw = matrix_to_quaternion(T[:3, :3])
    x, y, z = T[:3, 3]
    pose = ts.types["geometry_msgs/msg/Pose"](
        position=ts.types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
        orientation=ts.types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    return ts.types[POSE_STAMPED](header=_header(stamp, frame_id), pose=pose)


def transform_stamped_msg(T: np.ndarray, stamp: int, parent: str, child: str) -> Any:
    """A ``geometry_msgs/TransformStamped``: pose ``T`` [4, 4] of ``child`` in ``parent``."""
    ts = typestore()
    T = np.asarray(T, dtype=np.float64)
    qx, qy, qz, qw = matrix_to_quaternion(T[:3, :3])
    x, y, z = T[:3, 3]
    tf = ts.types["geometry_msgs/msg/Transform"](
        translation=ts.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z)),
        rotation=ts.types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    return ts.types["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp, parent), child_frame_id=child, transform=tf
    )


# ----------------------------------------------------------------------------- decode


def decode_image(msg: Any, field: str = "image") -> tuple[np.ndarray, str]:
    """Pixel array [H, W, C] (native-endian copy) and encoding of a ``sensor_msgs/Image``.

    Raises:
        MessageError: naming ``field`` for an unknown encoding, a ``step`` shorter than a row
            or a data buffer shorter than ``step * height``.
    """
    enc = str(msg.encoding)
    if enc not in ENCODINGS:
        raise MessageError(f"{field}.encoding", enc, f"one of {sorted(ENCODINGS)}")
    char, channels = ENCODINGS[enc]
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype((">" if msg.is_bigendian else "<") + char)
    row = W * channels * dtype.itemsize
    if H <= 0 or W <= 0:
        raise MessageError(f"{field}.size", f"{W}x{H}", "a non-empty image")
    if step < row:
        raise MessageError(f"{field}.step", step, f">= {row} bytes for {W} px of {enc}")
    raw = msg.data
    data = (
        np.frombuffer(raw, dtype=np.uint8)
        if isinstance(raw, (bytes, bytearray))
        else np.asarray(raw).reshape(-1)
    )
    if data.dtype != np.uint8:
        raise MessageError(f"{field}.data", f"dtype {data.dtype}", "bytes")
    if data.size < step * H:
        raise MessageError(f"{field}.data", f"{data.size} bytes", f">= step * height = {step * H}")
    rows = data[: step * H].reshape(H, step)[:, :row]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(H, W, channels)
    return pixels.astype(dtype.newbyteorder("="), copy=True), enc


def decode_color(msg: Any) -> np.ndarray:
    """[H, W, 3] uint8 RGB from an rgb8 / bgr8 / rgba8 / bgra8 / 8UC3 (BGR) / mono8 image."""
    px, enc = decode_image(msg, "color")
    if px.dtype != np.uint8:
        raise MessageError("color.encoding", enc, "an 8-bit colour encoding")
    if enc in ("bgr8", "bgra8", "8UC3"):
        px = px[..., 2::-1]
    elif enc in ("mono8", "8UC1"):
        px = np.repeat(px, 3, axis=2)
    return np.ascontiguousarray(px[..., :3])


def decode_depth(msg: Any) -> np.ndarray:
    """[H, W] float32 depth in metres from 32FC1 / 64FC1 (metres) or 16UC1 / mono16 (mm)."""
    px, enc = decode_image(msg, "depth")
    if enc in ("16UC1", "mono16"):
        return px[..., 0].astype(np.float32) * np.float32(0.001)
    if enc in ("32FC1", "64FC1"):
        return px[..., 0].astype(np.float32)
    raise MessageError("depth.encoding", enc, "32FC1, 64FC1 (m), 16UC1 or mono16 (mm)")


def decode_labels(msg: Any) -> np.ndarray:
    """[H, W] int64 class ids from a single-channel integer image."""
    px, enc = decode_image(msg, "labels")
    if px.shape[2] != 1 or not np.issubdtype(px.dtype, np.integer):
        raise MessageError("labels.encoding", enc, "mono8, 8UC1, 16UC1, mono16 or 32SC1")
    return px[..., 0].astype(np.int64)


def decode_confidence(msg: Any) -> np.ndarray:
    """[H, W] float32 confidence from 32FC1 / 64FC1 (as is) or mono8 / 8UC1 (divided by 255)."""
    px, enc = decode_image(msg, "confidence")
    if enc in ("32FC1", "64FC1"):
        return px[..., 0].astype(np.float32)
    if enc in ("mono8", "8UC1"):
        return px[..., 0].astype(np.float32) / np.float32(255.0)
    raise MessageError("confidence.encoding", enc, "32FC1, 64FC1 or mono8")


def decode_camera_info(msg: Any) -> CameraIntrinsics:
    """Intrinsics of a ``sensor_msgs/CameraInfo`` of rectified images (principal point +0.5 px).

    Raises:
        MessageError: for binning or a region of interest, intrinsics that do not validate, or
            non-zero distortion coefficients (``camera_info.d``; :func:`decode_camera_model`
            returns them instead).
    """
    K, distortion = decode_camera_model(msg)
    if distortion is not None:
        raise MessageError(
            "camera_info.d",
            f"{[float(v) for v in msg.d]} ({msg.distortion_model})",
            "zero distortion coefficients (rectified images); bag replay undistorts plumb_bob and "
            "rational_polynomial images",
        )
    return K


def decode_camera_model(msg: Any) -> tuple[CameraIntrinsics, Distortion | None]:
    """Intrinsics and lens distortion (None when ``d`` is all zero) of a ``sensor_msgs/CameraInfo``.

    Raises:
        MessageError: for binning, a region of interest, intrinsics that do not validate, or
            non-zero ``camera_info.d`` of a model other than plumb_bob / rational_polynomial.
    """
    try:
        distortion = Distortion.from_camera_info(str(msg.distortion_model), np.asarray(msg.d))
    except ValidationError as e:
        raise MessageError(e.field, e.value, e.expected) from None
    return _pinhole(msg), distortion


def _pinhole(msg: Any) -> CameraIntrinsics:
    if int(msg.binning_x) > 1 or int(msg.binning_y) > 1:
        raise MessageError("camera_info.binning", (msg.binning_x, msg.binning_y), "no binning")
    if int(msg.roi.width) or int(msg.roi.height):
        raise MessageError("camera_info.roi", (msg.roi.width, msg.roi.height), "no region of interest")
    k = np.asarray(msg.k, dtype=np.float64)
    if k.shape != (9,):
        raise MessageError("camera_info.k", f"{k.size} values", "9 values")
    try:
        return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2] + 0.5, k[5] + 0.5)
    except ValidationError as e:
        raise MessageError(f"camera_info.{e.field.split('.')[-1]}", e.value, e.expected) from None


def decode_pose(pose: Any) -> np.ndarray:
    """[4, 4] rigid transform of a ``geometry_msgs/Pose``."""
    T = np.eye(4)
    q = pose.orientation
    T[:3, :3] = quaternion_to_matrix([q.x, q.y, q.z, q.w])
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    if not np.all(np.isfinite(T)):
        raise MessageError("pose.position", T[:3, 3].tolist(), "finite coordinates")
    return T


def decode_transform(transform: Any) -> np.ndarray:
    """[4, 4] rigid transform of a ``geometry_msgs/Transform``."""
    T = np.eye(4)
    q = transform.rotation
    T[:3, :3] = quaternion_to_matrix([q.x, q.y, q.z, q.w])
    v = transform.translation
    T[:3, 3] = [v.x, v.y, v.z]
    if not np.all(np.isfinite(T)):
        raise MessageError("transform.translation", T[:3, 3].tolist(), "finite coordinates")
    return T


def frame_messages(frame: Any, topics: Any, stamp: int) -> list[tuple[str, Any]]:
    """The standard ROS 2 messages of one frame as ``(topic, message)`` pairs, one header stamp.

    Camera info, pose (``geometry_msgs/PoseStamped`` in ``topics.world_frame``), colour
    (``rgb8``), depth (``32FC1`` metres), and when present labels (``mono8``), confidence
    (``32FC1``) and the simulator's ground truth (true classes, instances, noise-free depth and
    colour, the stuff mask and the frame index). Topics set to None are left out.

    Args:
        frame: a :class:`~octosplat.core.types.Frame`.
        topics: a :class:`~octosplat.io.bag_topics.BagTopics`.
        stamp: header stamp in nanoseconds.
    """
    t, s, cam = topics, int(stamp), topics.camera_frame
    out: list[tuple[str | None, Any]] = [
        (t.camera_info, camera_info_msg(frame.intrinsics, s, cam)),
        (t.pose, pose_stamped_msg(frame.T_world_cam, s, t.world_frame)),
        (t.color, image_msg(frame.rgb, "rgb8", s, cam)),
        (t.depth, image_msg(frame.depth, "32FC1", s, cam)),
    ]
    if frame.labels is not None:
        out.append((t.labels, image_msg(frame.labels.astype(np.uint8), "mono8", s, cam)))
        out.append((t.confidence, image_msg(frame.confidence, "32FC1", s, cam)))
    gt = frame.ground_truth
    if gt is not None:
        out.append((t.gt_labels, image_msg(np.asarray(gt.labels).astype(np.uint8), "mono8", s, cam)))
        out.append((t.gt_depth, image_msg(np.asarray(gt.depth, dtype=np.float32), "32FC1", s, cam)))
        out.append((t.gt_instances, image_msg(np.asarray(gt.instances).astype(np.int32), "32SC1", s, cam)))
        if gt.stuff is not None:
            out.append((t.gt_stuff, image_msg(np.asarray(gt.stuff).astype(np.uint8), "mono8", s, cam)))
        if gt.rgb is not None:
            out.append((t.gt_rgb, image_msg(np.asarray(gt.rgb, dtype=np.uint8), "rgb8", s, cam)))
        index = np.full((1, 1), int(frame.frame_id), dtype=np.int32)
        out.append((t.gt_frame_id, image_msg(index, "32SC1", s, cam)))
    return [(topic, msg) for topic, msg in out if topic is not None]
