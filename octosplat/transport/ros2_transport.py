"""ROS 2 transport through rclpy, for machines with ROS 2 installed (apt, not pip).

Subscribes to the camera topics as raw CDR (``raw=True``), so frames are assembled and decoded
exactly as over Zenoh (:mod:`octosplat.transport.assembly`), and publishes joint goals as
``trajectory_msgs/msg/JointTrajectory``, base goals as ``geometry_msgs/msg/PoseStamped`` and the
status, fruit table and fruit points of :mod:`octosplat.transport.products`. rclpy is imported
only when this transport is built; without it the build fails with a message saying how to get it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import PluginError
from octosplat.core.interfaces import BuildContext, Transport
from octosplat.core.types import Frame
from octosplat.transport.assembly import (
    ROLES,
    CameraStreamConfig,
    FrameAssembler,
    base_goal_cdr,
    joint_trajectory_cdr,
)

log = logging.getLogger(__name__)


def _rclpy() -> Any:
    try:
        import rclpy

        return rclpy
    except ImportError as e:
        raise PluginError(
            "the ros2 transport needs rclpy: install ROS 2 (e.g. apt install ros-jazzy-ros-base) and "
            "'source /opt/ros/jazzy/setup.bash' before running, or use the zenoh transport"
        ) from e


class Ros2Transport(Transport):
    """Frames from ROS 2 camera topics via rclpy; joint goals published as a JointTrajectory."""

    name: ClassVar[str] = "ros2"

    class Config(CameraStreamConfig):
        """rclpy node, topics and QoS."""

        type: Literal["ros2"] = "ros2"
        node_name: str = Field("octosplat_mapper", description="Name of the ROS 2 node.")
        sensor_qos: bool = Field(
            True, description="Subscribe with the sensor-data QoS (best effort, keep last 5)."
        )

    def __init__(self, config: Config | None = None, context: BuildContext | None = None) -> None:
        super().__init__(config or self.Config(), context)
        rclpy = _rclpy()
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from rosidl_runtime_py.utilities import get_message

        cfg = self.config
        self._rclpy = rclpy
        self._ctx = rclpy.Context()
        rclpy.init(context=self._ctx)  # Jazzy's init is not a context manager
        self.node = rclpy.create_node(cfg.node_name, context=self._ctx)
        self.assembler = FrameAssembler(cfg.sync_tolerance, cfg.expect_labels, max_frames=cfg.max_frames)
        self.stats = self.assembler.stats
        qos = qos_profile_sensor_data if cfg.sensor_qos else 10
        self._subs = []
        for role, (msgtype, _) in ROLES.items():
            topic = getattr(cfg.topics, role)
            if topic:
                self._subs.append(
                    self.node.create_subscription(
                        get_message(msgtype), topic, self._handler(role), qos, raw=True
                    )
                )
        self._traj_type = get_message("trajectory_msgs/msg/JointTrajectory")
        self._goal_pub = self.node.create_publisher(self._traj_type, cfg.joint_goal_topic, 10)
        self._get_message = get_message
        self._publishers: dict[str, tuple[Any, Any]] = {}
        self._executor = SingleThreadedExecutor(context=self._ctx)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._executor.spin, name="octosplat-ros2", daemon=True)
        self._thread.start()
        self._closed = False

    def _handler(self, role: str):
        def on_message(raw: bytes) -> None:
            self.assembler.add(role, bytes(raw))

        return on_message

    def frames(self) -> Iterator[Frame]:
        """Complete frames as they arrive, until :meth:`close`."""
        return self.assembler.frames()

    def next_frame(self, timeout: float) -> Frame | None:
        """The next complete frame, or None after ``timeout`` seconds."""
        return self.assembler.next_frame(timeout)

    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str], seconds: float = 2.0) -> None:
        """Publish a one-point JointTrajectory reaching ``joints`` [n] (radians) in ``seconds``."""
        from rclpy.serialization import deserialize_message

        raw = joint_trajectory_cdr(joints, list(names), seconds)
        self._goal_pub.publish(deserialize_message(raw, self._traj_type))

    def _publish_cdr(self, topic: str, msgtype: str, raw: bytes) -> None:
        """Publish CDR bytes of ``msgtype`` on ``topic`` (publisher created on first use)."""
        from rclpy.serialization import deserialize_message

        if topic not in self._publishers:
            cls = self._get_message(msgtype)
            self._publishers[topic] = (cls, self.node.create_publisher(cls, topic, 10))
        cls, pub = self._publishers[topic]
        pub.publish(deserialize_message(raw, cls))

    def send_base_goal(self, T_world_base: np.ndarray) -> None:
        """Publish the mobile base's goal ``T_world_base`` [4, 4] (world) on ``base_goal_topic``."""
        topic = self.config.base_goal_topic
        if topic:
            raw = base_goal_cdr(T_world_base, self.config.topics.world_frame, time.time_ns())
            self._publish_cdr(topic, "geometry_msgs/msg/PoseStamped", raw)

    def publish_status(self, status: dict[str, Any]) -> None:
        """Publish ``status`` (JSON-serialisable, with a ``state``) on ``status_topic``."""
        from octosplat.transport.products import STRING, cdr, string_msg

        if self.config.status_topic:
            self._publish_cdr(self.config.status_topic, STRING, cdr(string_msg(json.dumps(status))))

    def publish_products(
        self, fruit_rows: list[dict], fruit_points: np.ndarray, status: dict[str, Any]
    ) -> None:
        """Publish the fruit table, the fruit points [N, 3] (world, metres) and ``status``."""
        from octosplat.transport import products as p

        cfg = self.config
        if cfg.fruits_topic:
            self._publish_cdr(cfg.fruits_topic, p.STRING, p.cdr(p.string_msg(p.fruit_table_json(fruit_rows))))
        if cfg.fruit_points_topic:
            msg = p.point_cloud2_msg(fruit_points, time.time_ns(), cfg.topics.world_frame)
            self._publish_cdr(cfg.fruit_points_topic, p.POINT_CLOUD2, p.cdr(msg))
        self.publish_status(status)

    def close(self) -> None:
        """Stop spinning, destroy the node and shut this transport's ROS context down."""
        if self._closed:
            return
        self._closed = True
        self.assembler.close()
        self._executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self._ctx)
