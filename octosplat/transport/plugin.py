"""Registers the core transports: in-process, Zenoh, and ROS 2 (rclpy, imported when built)."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_transports(register):
    from octosplat.transport.inprocess import InProcessTransport

    register(InProcessTransport)
    from octosplat.transport.zenoh_transport import ZenohTransport

    register(ZenohTransport)
    from octosplat.transport.ros2_transport import Ros2Transport

    register(Ros2Transport)
