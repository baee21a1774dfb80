"""Zenoh transport: camera frames in and joint goals out as ROS 2 CDR messages.

Key expressions follow zenoh-bridge-ros2dds: a ROS topic ``/camera/color/image_raw`` is the key
``camera/color/image_raw`` (prefixed by ``namespace`` when set), and payloads are the CDR bytes
of the standard message types, encoded and decoded with rosbags (ROS 2 Jazzy). So the mapper
talks to a robot's ROS 2 stack through the bridge without rclpy. The defaults listen and connect
on loopback only; anything wider is an explicit config choice.

Messages of one frame share a header stamp; a frame is emitted once colour, depth, camera info
and pose with the same stamp (within ``sync_tolerance``) have arrived. Corrupt messages and
frames that fail validation are dropped and counted in :attr:`ZenohTransport.stats`.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections import Counter, OrderedDict
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext, PluginConfig, Transport
from octosplat.core.types import Frame
from octosplat.io.bag_topics import BagTopics
from octosplat.io.ros_messages import (
    decode_camera_info,
    decode_color,
    decode_confidence,
    decode_depth,
    decode_labels,
    decode_pose,
    frame_messages,
    peek_header_stamp,
    typestore,
)

log = logging.getLogger(__name__)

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


class ZenohTransport(Transport):
    """Frames from ROS 2 topics over Zenoh; joint goals as ``trajectory_msgs/JointTrajectory``."""

    name: ClassVar[str] = "zenoh"

    class Config(PluginConfig):
        """Zenoh session and topic names (zenoh-bridge-ros2dds key mapping)."""

        type: Literal["zenoh"] = "zenoh"
        mode: Literal["peer", "client"] = Field("peer", description="Zenoh session mode.")
        connect: list[str] = Field(
            default_factory=lambda: ["tcp/127.0.0.1:7447"],
            description="Endpoints to connect to (the bridge or a router); loopback by default.",
        )
        listen: list[str] = Field(
            default_factory=list, description="Endpoints to listen on (none by default)."
        )
        multicast_scouting: bool = Field(
            False, description="Discover peers by multicast (off: explicit endpoints)."
        )
        namespace: str = Field("", description="Key prefix the bridge adds to every topic (its 'namespace').")
        topics: BagTopics = Field(
            default_factory=BagTopics, description="ROS topic names of the camera streams."
        )
        joint_goal_topic: str = Field(
            "/octosplat/joint_goal",
            description="Topic of the arm's joint goals (trajectory_msgs/JointTrajectory).",
        )
        sync_tolerance: float = Field(
            0.015, ge=0, description="Seconds two stamps may differ within one frame."
        )
        expect_labels: bool = Field(
            False, description="Frames carry labels and confidence (segmented upstream); else segmented here."
        )
        max_pending: int = Field(16, ge=1, description="Incomplete frames kept before the oldest is dropped.")
        max_frames: int = Field(4, ge=1, description="Complete frames buffered before the oldest is dropped.")

    def __init__(self, config: Config | None = None, context: BuildContext | None = None) -> None:
        super().__init__(config or self.Config(), context)
        import zenoh

        cfg = self.config
        zc = zenoh.Config()
        zc.insert_json5("mode", json.dumps(cfg.mode))
        zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
        zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
        zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
        self.session = zenoh.open(zc)
        self.stats: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._pending: OrderedDict[int, dict[str, bytes]] = OrderedDict()
        self._frames: queue.Queue[Frame | None] = queue.Queue()
        self._tol = int(round(cfg.sync_tolerance * 1e9))
        self._count = 0
        self._closed = False
        self._subscribers = []
        for role in ROLES:
            topic = getattr(cfg.topics, role)
            if topic:
                self._subscribers.append(
                    self.session.declare_subscriber(self.key(topic), self._handler(role))
                )
        self._goal_pub = self.session.declare_publisher(self.key(cfg.joint_goal_topic))

    def key(self, topic: str) -> str:
        """The Zenoh key of a ROS topic (leading slash dropped, namespace prefixed)."""
        parts = [p for p in (self.config.namespace.strip("/"), topic.strip("/")) if p]
        return "/".join(parts)

    # -- receiving -------------------------------------------------------------------------
    def _handler(self, role: str):
        def on_sample(sample: Any) -> None:  # runs on a Zenoh thread: no Zenoh calls here
            raw = sample.payload.to_bytes()
            try:
                stamp = peek_header_stamp(raw)
            except ValidationError:
                self.stats["corrupt"] += 1
                return
            self._add(role, stamp, raw)

        return on_sample

    def _add(self, role: str, stamp: int, raw: bytes) -> None:
        with self._lock:
            key = next((s for s in self._pending if abs(s - stamp) <= self._tol), stamp)
            parts = self._pending.setdefault(key, {})
            parts[role] = raw
            wanted = REQUIRED + (("labels", "confidence") if self.config.expect_labels else ())
            if not all(r in parts for r in wanted):
                while len(self._pending) > self.config.max_pending:
                    self._pending.popitem(last=False)
                    self.stats["incomplete_dropped"] += 1
                return
            del self._pending[key]
        frame = self._build(key, parts)
        if frame is None:
            return
        while self._frames.qsize() >= self.config.max_frames:
            try:
                self._frames.get_nowait()
                self.stats["frames_dropped"] += 1
            except queue.Empty:
                break
        self._frames.put(frame)

    def _build(self, stamp: int, parts: dict[str, bytes]) -> Frame | None:
        ts = typestore()
        decoded: dict[str, Any] = {}
        for role, raw in parts.items():
            msgtype, decode = ROLES[role]
            try:
                decoded[role] = decode(ts.deserialize_cdr(raw, msgtype))
            except ValidationError as e:
                self.stats[f"invalid {e.field}"] += 1
                return None
            except Exception:  # noqa: BLE001 - corrupt CDR raises many kinds of errors
                self.stats[f"corrupt {role}"] += 1
                return None
        labels, conf = decoded.get("labels"), decoded.get("confidence")
        try:
            frame = Frame(
                rgb=decoded["color"],
                depth=decoded["depth"],
                intrinsics=decoded["camera_info"],
                T_world_cam=decoded["pose"],
                timestamp=stamp / 1e9,
                labels=labels,
                confidence=conf if labels is not None else None,
                frame_id=self._count,
                extras={"stamp_ns": stamp},
            )
        except ValidationError as e:
            self.stats[f"invalid {e.field}"] += 1
            return None
        self._count += 1
        self.stats["frames"] += 1
        return frame

    def frames(self) -> Iterator[Frame]:
        """Complete frames as they arrive, until :meth:`close`."""
        while True:
            frame = self._frames.get()
            if frame is None:
                return
            yield frame

    def next_frame(self, timeout: float) -> Frame | None:
        """The next complete frame, or None after ``timeout`` seconds."""
        try:
            return self._frames.get(timeout=timeout)
        except queue.Empty:
            return None

    # -- sending ---------------------------------------------------------------------------
    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str], seconds: float = 2.0) -> None:
        """Publish a one-point ``JointTrajectory`` reaching ``joints`` [n] (radians) in ``seconds``."""
        q = np.asarray(joints, dtype=np.float64).reshape(-1)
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
        header = T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
        )
        msg = T["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=list(names), points=[point])
        self._goal_pub.put(bytes(ts.serialize_cdr(msg, msg.__msgtype__)))

    def publish_frame(self, frame: Frame, stamp: int | None = None) -> None:
        """Publish ``frame`` on the camera topics (what a robot, a simulator or a bridge sends)."""
        s = int(round(frame.timestamp * 1e9)) if stamp is None else int(stamp)
        ts = typestore()
        for topic, msg in frame_messages(frame, self.config.topics, s):
            if topic in {getattr(self.config.topics, r) for r in ROLES}:
                self.session.put(self.key(topic), bytes(ts.serialize_cdr(msg, msg.__msgtype__)))

    def close(self) -> None:
        """Undeclare everything and close the session (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        self._frames.put(None)
        for sub in self._subscribers:
            sub.undeclare()
        self._goal_pub.undeclare()
        self.session.close()


def decode_joint_goal(raw: bytes) -> tuple[list[str], np.ndarray]:
    """``(joint_names, positions)`` of a CDR ``JointTrajectory``'s first point."""
    msg = typestore().deserialize_cdr(raw, "trajectory_msgs/msg/JointTrajectory")
    if not msg.points:
        raise ValidationError("joint_goal.points", "[]", "at least one trajectory point")
    return list(msg.joint_names), np.asarray(msg.points[0].positions, dtype=np.float64)
