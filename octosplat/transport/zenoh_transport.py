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
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.interfaces import BuildContext, Transport
from octosplat.core.types import Frame
from octosplat.io.ros_messages import frame_messages, typestore
from octosplat.transport.assembly import (
    ROLES,
    CameraStreamConfig,
    FrameAssembler,
    decode_joint_goal,
    joint_trajectory_cdr,
)

log = logging.getLogger(__name__)

__all__ = ["ZenohTransport", "decode_joint_goal"]


class ZenohTransport(Transport):
    """Frames from ROS 2 topics over Zenoh; joint goals as ``trajectory_msgs/JointTrajectory``."""

    name: ClassVar[str] = "zenoh"

    class Config(CameraStreamConfig):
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
        max_pending: int = Field(16, ge=1, description="Incomplete frames kept before the oldest is dropped.")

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
        self.assembler = FrameAssembler(
            cfg.sync_tolerance, cfg.expect_labels, cfg.max_pending, cfg.max_frames
        )
        self.stats = self.assembler.stats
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

    def _handler(self, role: str):
        def on_sample(sample: Any) -> None:  # runs on a Zenoh thread: no Zenoh calls here
            self.assembler.add(role, sample.payload.to_bytes())

        return on_sample

    def frames(self) -> Iterator[Frame]:
        """Complete frames as they arrive, until :meth:`close`."""
        return self.assembler.frames()

    def next_frame(self, timeout: float) -> Frame | None:
        """The next complete frame, or None after ``timeout`` seconds."""
        return self.assembler.next_frame(timeout)

    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str], seconds: float = 2.0) -> None:
        """Publish a one-point ``JointTrajectory`` reaching ``joints`` [n] (radians) in ``seconds``."""
        self._goal_pub.put(joint_trajectory_cdr(joints, list(names), seconds))

    def publish_frame(self, frame: Frame, stamp: int | None = None) -> None:
        """Publish ``frame`` on the camera topics (what a robot, a simulator or a bridge sends)."""
        s = int(round(frame.timestamp * 1e9)) if stamp is None else int(stamp)
        ts = typestore()
        wanted = {getattr(self.config.topics, r) for r in ROLES}
        for topic, msg in frame_messages(frame, self.config.topics, s):
            if topic in wanted:
                self.session.put(self.key(topic), bytes(ts.serialize_cdr(msg, msg.__msgtype__)))

    def close(self) -> None:
        """Undeclare everything and close the session (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        self.assembler.close()
        for sub in self._subscribers:
            sub.undeclare()
        self._goal_pub.undeclare()
        self.session.close()
