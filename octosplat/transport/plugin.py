"""Registers the core transports: in-process, Zenoh, and ROS 2 (rclpy, imported when built)."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_transports(register):
    register("octosplat.transport.inprocess:InProcessTransport", name="inprocess")
    register("octosplat.transport.zenoh_transport:ZenohTransport", name="zenoh")
    register("octosplat.transport.ros2_transport:Ros2Transport", name="ros2")
