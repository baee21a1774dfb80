"""Frames from streams of CDR-encoded ROS 2 messages: match by header stamp, decode, validate.

Shared by every transport that receives the standard camera topics (Zenoh, ROS 2): each
message arrives as raw CDR bytes with its role (colour, depth, camera info, pose, and
optionally labels and confidence). Each message is decoded and validated as it arrives; once a
stamp has every required role, the frame is built and queued, in stamp order and each stamp
once. Corrupt, truncated and invalid messages, invalid frames, duplicated frames and frames older
than the newest one passed on are dropped and counted by reason (:class:`FrameAssembler`).
"""

from __future__ import annotations

import logging
import threading
from collections import Counter, OrderedDict, deque
from collections.abc import Iterator
from typing import Any

from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig
from octosplat.core.types import Frame
from octosplat.io.bag_topics import BagTopics
from octosplat.io.ros_messages import (
    decode_camera_info,
    decode_color,
    decode_confidence,
    decode_depth,
    decode_labels,
    decode_pose,
    peek_header_stamp,
    typestore,
)
from octosplat.transport.frame_queue import FrameQueue

IMAGE = "sensor_msgs/msg/Image"
ROLES = {  # role -> (message type, decoder)
    "color": (IMAGE, decode_color),
    "depth": (IMAGE, decode_depth),
    "labels": (IMAGE, decode_labels),
    "confidence": (IMAGE, decode_confidence),
    "camera_info": ("sensor_msgs/msg/CameraInfo", decode_camera_info),
    "pose": ("geometry_msgs/msg/PoseStamped", lambda m: decode_pose(m.pose)),
}
REQUIRED = ("color", "depth", "camera_info", "pose")
LOG_EVERY = 100
"""A rejection reason is logged the first time and then every this many times."""

log = logging.getLogger(__name__)


class CameraStreamConfig(PluginConfig):
    """Settings every transport of the standard camera topics shares (Zenoh, ROS 2); each
    transport's config extends it with its own ``type`` and connection settings."""

    type: str
    topics: BagTopics = Field(default_factory=BagTopics, description="ROS topic names of the camera streams.")
    joint_goal_topic: str = Field(
        "/octosplat/joint_goal",
        description="Topic of the arm's joint goals (trajectory_msgs/JointTrajectory).",
    )
    base_goal_topic: str | None = Field(
        "/octosplat/base_goal",
        description="Topic of the mobile base's goal pose (geometry_msgs/PoseStamped in the world frame, "
        "sent when a viewpoint's base pose changes); null: not sent.",
    )
    status_topic: str | None = Field(
        "/octosplat/status", description="Topic of the mapper's status (std_msgs/String, JSON); null: off."
    )
    fruits_topic: str | None = Field(
        "/octosplat/fruits",
        description="Topic of the fruit table at the end of a run (std_msgs/String, JSON); null: off.",
    )
    fruit_points_topic: str | None = Field(
        "/octosplat/fruit_points",
        description="Topic of the fruit points at the end of a run (sensor_msgs/PointCloud2); null: off.",
    )
    sync_tolerance: float = Field(0.015, ge=0, description="Seconds two stamps may differ within one frame.")
    expect_labels: bool = Field(
        False, description="Frames carry labels and confidence (segmented upstream); else segmented here."
    )
    max_frames: int = Field(4, ge=1, description="Complete frames buffered before the oldest is dropped.")


class FrameAssembler:
    """Collects CDR messages by stamp and emits validated frames (thread-safe).

    Each message is decoded and validated as it arrives, so a corrupt or truncated copy on a
    topic never spoils the good message of the same stamp: it is rejected on its own and
    counted by role and reason in :attr:`stats` (``corrupt <role>``: the bytes do not decode as
    the role's message type, truncated ones included; ``invalid <field>``: decoded, but the
    value fails validation). A second message of a role a pending stamp already has is dropped
    (``duplicate_messages``; the first one is kept).

    Frames leave in stamp order, each stamp once: a completed frame whose stamp was already
    passed on is dropped (``duplicate_frames``), and so is one older than the newest frame
    passed on (``stale_frames``; the mapper never goes back in time). :meth:`reset_order`
    forgets the stamps passed on (a restarted robot whose clock starts over).

    Args:
        sync_tolerance: seconds two stamps may differ and still belong to one frame.
        expect_labels: wait for labels and confidence too (frames segmented upstream).
        max_pending: incomplete stamps kept before the oldest is dropped.
        max_frames: complete frames buffered before the oldest is dropped (newest wins).
        remember: stamps passed on that are remembered to recognise duplicates.
    """

    def __init__(
        self,
        sync_tolerance: float,
        expect_labels: bool = False,
        max_pending: int = 16,
        max_frames: int = 4,
        remember: int = 64,
    ) -> None:
        self.stats: Counter[str] = Counter()
        self._tol = int(round(sync_tolerance * 1e9))
        self._wanted = REQUIRED + (("labels", "confidence") if expect_labels else ())
        self._max_pending = max_pending
        self._lock = threading.Lock()
        self._pending: OrderedDict[int, dict[str, Any]] = OrderedDict()
        self._used: deque[int] = deque(maxlen=remember)
        self._newest: int | None = None
        self._frames = FrameQueue(max_frames)
        self._count = 0

    def add(self, role: str, raw: bytes) -> None:
        """Take one CDR message of ``role`` (see :data:`ROLES`); a message that does not
        decode or validate is counted and dropped, never raised."""
        decoded = self._decode(role, raw)
        if decoded is None:
            return
        stamp, value = decoded
        with self._lock:
            key = next((s for s in self._pending if abs(s - stamp) <= self._tol), stamp)
            parts = self._pending.setdefault(key, {})
            if role in parts:
                self.stats["duplicate_messages"] += 1
                return
            parts[role] = value
            if not all(r in parts for r in self._wanted):
                while len(self._pending) > self._max_pending:
                    self._pending.popitem(last=False)
                    self.stats["incomplete_dropped"] += 1
                return
            del self._pending[key]
            if any(abs(s - key) <= self._tol for s in self._used):
                self._count_drop("duplicate_frames", key)
                return
            if self._newest is not None and key < self._newest:
                self._count_drop("stale_frames", key)
                return
            frame = self._build(key, parts)
            if frame is None:
                return
            self._used.append(key)
            self._newest = key
        dropped = self._frames.put(frame)
        if dropped:
            self.stats["frames_dropped"] += dropped

    def reset_order(self) -> None:
        """Forget the stamps passed on: the next complete frame is taken whatever its stamp."""
        with self._lock:
            self._used.clear()
            self._newest = None

    def _decode(self, role: str, raw: bytes) -> tuple[int, Any] | None:
        """``(stamp ns, decoded value)`` of one message, or None (counted) when it is rejected."""
        msgtype, decode = ROLES[role]
        try:
            stamp = peek_header_stamp(raw)
        except ValidationError as e:  # the header itself does not read: corrupt or truncated
            self._reject(f"corrupt {role}", e)
            return None
        try:
            return stamp, decode(typestore().deserialize_cdr(raw, msgtype))
        except ValidationError as e:
            self._reject(f"invalid {e.field}", e)
        except Exception as e:  # noqa: BLE001 - corrupt CDR raises many kinds of errors
            self._reject(f"corrupt {role}", e)
        return None

    def _reject(self, reason: str, error: Exception) -> None:
        with self._lock:
            self.stats[reason] += 1
            n = self.stats[reason]
        if n == 1 or n % LOG_EVERY == 0:
            log.warning("message rejected (%s, %d so far): %s: %s", reason, n, type(error).__name__, error)

    def _count_drop(self, reason: str, stamp: int) -> None:
        self.stats[reason] += 1
        n = self.stats[reason]
        if n == 1 or n % LOG_EVERY == 0:
            what = "already passed on" if reason == "duplicate_frames" else "older than the newest frame"
            log.warning("frame at stamp %d dropped (%s, %d so far): %s", stamp, reason, n, what)

    def _build(self, stamp: int, parts: dict[str, Any]) -> Frame | None:
        labels, conf = parts.get("labels"), parts.get("confidence")
        try:
            frame = Frame(
                rgb=parts["color"],
                depth=parts["depth"],
                intrinsics=parts["camera_info"],
                T_world_cam=parts["pose"],
                timestamp=stamp / 1e9,
                labels=labels if conf is not None else None,
                confidence=conf if labels is not None else None,
                frame_id=self._count,
                extras={"stamp_ns": stamp},
            )
        except ValidationError as e:
            self.stats[f"invalid {e.field}"] += 1
            n = self.stats[f"invalid {e.field}"]
            if n == 1 or n % LOG_EVERY == 0:
                log.warning("frame rejected (invalid %s, %d so far): %s", e.field, n, e)
            return None
        self._count += 1
        self.stats["frames"] += 1
        return frame

    def frames(self) -> Iterator[Frame]:
        """Complete frames as they arrive, until :meth:`close`."""
        return self._frames.frames()

    def next_frame(self, timeout: float) -> Frame | None:
        """The next complete frame, or None after ``timeout`` seconds."""
        return self._frames.get(timeout)

    def close(self) -> None:
        """End :meth:`frames`."""
        self._frames.close()


def joint_trajectory_cdr(joints: Any, names: list[str], seconds: float) -> bytes:
    """CDR bytes of a one-point ``trajectory_msgs/JointTrajectory`` reaching ``joints`` in ``seconds``."""
    import numpy as np

    q = np.ascontiguousarray(joints, dtype=np.float64).reshape(-1)
    if len(q) != len(names) or not np.all(np.isfinite(q)):
        raise ValidationError("joint_goal", q.tolist(), f"{len(names)} finite joint positions")
    ts = typestore()
    T = ts.types
    sec = int(seconds)
    point = T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=q,
        velocities=np.zeros(0),
        accelerations=np.zeros(0),
        effort=np.zeros(0),
        time_from_start=T["builtin_interfaces/msg/Duration"](sec=sec, nanosec=int((seconds - sec) * 1e9)),
    )
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    msg = T["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=list(names), points=[point])
    return bytes(ts.serialize_cdr(msg, msg.__msgtype__))


def decode_joint_goal(raw: bytes) -> tuple[list[str], Any]:
    """``(joint_names, positions [n])`` of a CDR ``JointTrajectory``'s first point."""
    import numpy as np

    msg = typestore().deserialize_cdr(raw, "trajectory_msgs/msg/JointTrajectory")
    if not msg.points:
        raise ValidationError("joint_goal.points", "[]", "at least one trajectory point")
    return list(msg.joint_names), np.asarray(msg.points[0].positions, dtype=np.float64)


def base_goal_cdr(T_world_base: Any, frame_id: str, stamp: int = 0) -> bytes:
    """CDR bytes of a ``geometry_msgs/PoseStamped`` goal for the mobile base at ``T_world_base``
    [4, 4] in ``frame_id`` (the world frame).

    Raises:
        ValidationError: naming ``T_world_base`` when it is not a finite rigid transform.
    """
    from octosplat.core.types import check_rigid
    from octosplat.io.ros_messages import pose_stamped_msg

    msg = pose_stamped_msg(check_rigid(T_world_base, "T_world_base"), stamp, frame_id)
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def decode_base_goal(raw: bytes) -> Any:
    """[4, 4] base pose of a CDR ``geometry_msgs/PoseStamped`` goal."""
    return decode_pose(typestore().deserialize_cdr(raw, "geometry_msgs/msg/PoseStamped").pose)
