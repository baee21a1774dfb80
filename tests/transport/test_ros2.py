"""ROS 2 transport: runs wherever rclpy exists; elsewhere its build gives a clear error."""

import importlib.util
import time

import numpy as np
import pytest

from octosplat.core.errors import PluginError
from octosplat.transport.ros2_transport import Ros2Transport

HAS_RCLPY = importlib.util.find_spec("rclpy") is not None


@pytest.mark.skipif(HAS_RCLPY, reason="rclpy is installed here")
def test_without_rclpy_the_build_says_how_to_get_it():
    with pytest.raises(PluginError, match="rclpy"):
        Ros2Transport()


@pytest.mark.skipif(not HAS_RCLPY, reason="needs ROS 2 (rclpy)")
def test_frames_and_goals_over_ros2():
    from rclpy.serialization import serialize_message  # noqa: F401 - proves the API is there

    from octosplat.core.geometry import look_at
    from octosplat.core.types import CameraIntrinsics, Frame
    from octosplat.io.ros_messages import frame_messages, typestore

    t = Ros2Transport(Ros2Transport.Config(sensor_qos=False))
    try:
        from rclpy.serialization import deserialize_message
        from rosidl_runtime_py.utilities import get_message

        pubs = {}
        H, W = 12, 16
        f = Frame(
            np.zeros((H, W, 3), np.uint8),
            np.ones((H, W), np.float32),
            CameraIntrinsics(W, H, 10, 10, 8, 6),
            look_at([0, -0.5, 0.5], [0, 0, 0.5]),
            timestamp=3.0,
        )
        ts = typestore()
        for topic, msg in frame_messages(f, t.config.topics, 3_000_000_000):
            cls = get_message(msg.__msgtype__)
            pub = pubs.setdefault(topic, t.node.create_publisher(cls, topic, 10))
            time.sleep(0.2)
            pub.publish(deserialize_message(bytes(ts.serialize_cdr(msg, msg.__msgtype__)), cls))
        got = t.next_frame(timeout=5.0)
        assert got is not None and got.timestamp == pytest.approx(3.0)
        t.send_joint_goal(np.zeros(6), [f"joint{i}" for i in range(1, 7)])
    finally:
        t.close()
