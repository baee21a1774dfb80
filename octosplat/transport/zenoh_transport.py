"""Zenoh transport: camera frames in and joint goals out as ROS 2 CDR messages.

Key expressions follow zenoh-bridge-ros2dds: a ROS topic ``/camera/color/image_raw`` is the key
``camera/color/image_raw`` (prefixed by ``namespace`` when set), and payloads are the CDR bytes
of the standard message types, encoded and decoded with rosbags (ROS 2 Jazzy). So the mapper
talks to a robot's ROS 2 stack through the bridge without rclpy. The defaults listen and connect
on loopback only; anything wider is an explicit config choice.

Messages of one frame share a header stamp; a frame is emitted once colour, depth, camera info
and pose with the same stamp (within ``sync_tolerance``) have arrived. Corrupt messages and
frames that fail validation are dropped and counted in :attr:`ZenohTransport.stats`, and so are
messages larger than ``max_payload_bytes`` (never decoded). Payloads are only ever parsed as CDR,
never unpickled. Links may use TLS and user/password authentication
(:mod:`octosplat.transport.zenoh_security`).

Out go joint goals (``trajectory_msgs/JointTrajectory``), the mobile base's goal pose
(``geometry_msgs/PoseStamped``), a status string and, at the end of a run, the fruit table and
fruit point cloud (:mod:`octosplat.transport.products`). A goal is sent once some subscriber
(the bridge, or a simulated robot) matches its key, so a goal is not lost while the link comes up.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from octosplat.core.errors import PluginError
from octosplat.core.interfaces import BuildContext, Transport
from octosplat.core.types import Frame
from octosplat.io.ros_messages import frame_messages, typestore
from octosplat.transport.assembly import (
    ROLES,
    CameraStreamConfig,
    FrameAssembler,
    base_goal_cdr,
    decode_joint_goal,
    joint_trajectory_cdr,
)
from octosplat.transport.zenoh_security import ZenohAuth, ZenohTls, check_endpoints, security_settings

log = logging.getLogger(__name__)

__all__ = ["ZenohTransport", "decode_joint_goal", "open_session", "topic_key"]


def topic_key(namespace: str, topic: str) -> str:
    """The Zenoh key of a ROS topic as zenoh-bridge-ros2dds maps it: leading slash dropped,
    the bridge's ``namespace`` prefixed (``/robot1`` + ``/camera/pose`` -> ``robot1/camera/pose``)."""
    parts = [p for p in (namespace.strip("/"), topic.strip("/")) if p]
    return "/".join(parts)


def open_session(
    mode: str,
    connect: Sequence[str],
    listen: Sequence[str],
    multicast_scouting: bool = False,
    tls: ZenohTls | None = None,
    auth: ZenohAuth | None = None,
) -> Any:
    """A Zenoh session with explicit endpoints (no multicast discovery unless asked), its
    ``tls/`` links and authentication set from ``tls`` and ``auth``.

    Raises:
        ValidationError: naming the ``transport.tls`` / ``transport.auth`` field of a missing
            file or password variable, or endpoints that do not match the certificates.
        PluginError: naming the endpoints when the session cannot be opened (e.g. the listen
            port is taken).
    """
    import zenoh

    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(mode))
    zc.insert_json5("connect/endpoints", json.dumps(list(connect)))
    zc.insert_json5("listen/endpoints", json.dumps(list(listen)))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    for key, value in security_settings(tls, auth, connect, listen).items():
        zc.insert_json5(key, json.dumps(value))
    try:
        return zenoh.open(zc)
    except Exception as e:  # zenoh raises its own ZError
        raise PluginError(
            f"cannot open a Zenoh {mode} session (connect {list(connect)}, listen {list(listen)}): {e}"
        ) from e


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
        match_timeout: float = Field(
            10.0,
            ge=0,
            description="Seconds a goal waits for a subscriber on its key (the bridge or the robot) "
            "before it is refused.",
        )
        tls: ZenohTls | None = Field(
            None, description="Certificates of tls/ endpoints (Zenoh's transport/link/tls keys); null: none."
        )
        auth: ZenohAuth | None = Field(
            None, description="User/password authentication (Zenoh's transport/auth/usrpwd keys); null: none."
        )
        max_payload_bytes: int = Field(
            16 * 2**20,
            ge=1024,
            description="Largest message accepted (bytes); larger ones are counted and dropped undecoded "
            "(16 MiB: 1080p RGB or 32FC1 depth).",
        )

        @model_validator(mode="after")
        def _endpoints_match_tls(self) -> ZenohTransport.Config:
            check_endpoints(self.tls, self.connect, self.listen)
            return self

    def __init__(self, config: Config | None = None, context: BuildContext | None = None) -> None:
        super().__init__(config or self.Config(), context)
        cfg = self.config
        self.session = open_session(
            cfg.mode, cfg.connect, cfg.listen, cfg.multicast_scouting, tls=cfg.tls, auth=cfg.auth
        )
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
        self._publishers: dict[str, Any] = {}
        self._goal_pub = self._publisher(cfg.joint_goal_topic)

    def key(self, topic: str) -> str:
        """The Zenoh key of a ROS topic (leading slash dropped, namespace prefixed)."""
        return topic_key(self.config.namespace, topic)

    def _publisher(self, topic: str) -> Any:
        """The (reliable, blocking) publisher of ``topic``, declared on first use."""
        import zenoh

        if topic not in self._publishers:
            self._publishers[topic] = self.session.declare_publisher(
                self.key(topic), congestion_control=zenoh.CongestionControl.BLOCK
            )
        return self._publishers[topic]

    def _wait_for_subscriber(self, pub: Any, topic: str) -> None:
        deadline = time.monotonic() + self.config.match_timeout
        while not pub.matching_status.matching:
            if time.monotonic() >= deadline:
                raise PluginError(
                    f"no subscriber on {self.key(topic)!r} within {self.config.match_timeout} s "
                    f"(is the bridge or robot up at {self.config.connect or self.config.listen}?)"
                )
            time.sleep(0.02)

    def robot_connected(self) -> bool:
        """Whether something (the bridge, the robot) subscribes to the joint-goal key now."""
        return bool(self._goal_pub.matching_status.matching)

    @property
    def counters(self) -> dict[str, int]:
        """Frames received, dropped and rejected (see
        :func:`~octosplat.transport.products.transport_counters`)."""
        from octosplat.transport.products import transport_counters

        return transport_counters(self)

    def _handler(self, role: str):
        limit = self.config.max_payload_bytes

        def on_sample(sample: Any) -> None:  # runs on a Zenoh thread: no Zenoh calls here
            size = len(sample.payload)
            if size > limit:  # counted and dropped before it is copied or parsed
                self.stats[f"invalid {role}.payload_bytes"] += 1
                if self.stats[f"invalid {role}.payload_bytes"] == 1:
                    log.warning(
                        "dropping %d-byte messages on %s: more than transport.max_payload_bytes = %d",
                        size, sample.key_expr, limit,
                    )
                return
            self.assembler.add(role, sample.payload.to_bytes())

        return on_sample

    def frames(self) -> Iterator[Frame]:
        """Complete frames as they arrive, until :meth:`close`."""
        return self.assembler.frames()

    def next_frame(self, timeout: float) -> Frame | None:
        """The next complete frame, or None after ``timeout`` seconds."""
        return self.assembler.next_frame(timeout)

    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str], seconds: float = 2.0) -> None:
        """Publish a one-point ``JointTrajectory`` reaching ``joints`` [n] (radians) in ``seconds``.

        Raises:
            ValidationError: naming ``joint_goal`` for a wrong count or non-finite values.
            PluginError: when nothing subscribes to the goal key within ``match_timeout``.
        """
        raw = joint_trajectory_cdr(joints, list(names), seconds)
        self._wait_for_subscriber(self._goal_pub, self.config.joint_goal_topic)
        self._goal_pub.put(raw)

    def send_base_goal(self, T_world_base: np.ndarray) -> None:
        """Publish the mobile base's goal pose ``T_world_base`` [4, 4] (world frame) as a
        ``PoseStamped`` on ``base_goal_topic`` (nothing when that is null)."""
        topic = self.config.base_goal_topic
        if not topic:
            return
        raw = base_goal_cdr(T_world_base, self.config.topics.world_frame, time.time_ns())
        pub = self._publisher(topic)
        self._wait_for_subscriber(pub, topic)
        pub.put(raw)

    def publish_status(self, status: dict[str, Any]) -> None:
        """Publish ``status`` (JSON-serialisable, with a ``state``) on ``status_topic``."""
        from octosplat.transport.products import cdr, string_msg

        if self.config.status_topic:
            self._publisher(self.config.status_topic).put(cdr(string_msg(json.dumps(status))))

    def publish_products(
        self, fruit_rows: list[dict], fruit_points: np.ndarray, status: dict[str, Any]
    ) -> None:
        """Publish the fruit table, the fruit points [N, 3] (world, metres) and ``status``."""
        from octosplat.transport.products import cdr, fruit_table_json, point_cloud2_msg, string_msg

        cfg = self.config
        if cfg.fruits_topic:
            self._publisher(cfg.fruits_topic).put(cdr(string_msg(fruit_table_json(fruit_rows))))
        if cfg.fruit_points_topic:
            msg = point_cloud2_msg(fruit_points, time.time_ns(), cfg.topics.world_frame)
            self._publisher(cfg.fruit_points_topic).put(cdr(msg))
        self.publish_status(status)

    def publish_frame(self, frame: Frame, stamp: int | None = None) -> None:
        """Publish ``frame`` on the camera topics (what a robot, a simulator or a bridge sends):
        colour, depth, camera info, pose, and labels and confidence when the frame has them; never
        its ground truth."""
        s = int(round(frame.timestamp * 1e9)) if stamp is None else int(stamp)
        ts = typestore()
        wanted = {getattr(self.config.topics, r) for r in ROLES}
        for topic, msg in frame_messages(frame, self.config.topics, s):
            if topic in wanted:
                self._publisher(topic).put(bytes(ts.serialize_cdr(msg, msg.__msgtype__)))

    def close(self) -> None:
        """Undeclare everything and close the session, releasing its ports (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        self.assembler.close()
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self.session.close()
