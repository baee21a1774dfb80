"""Registers the core transports: in-process, Zenoh, and ROS 2 (rclpy, imported when built), and
the ``upstream`` segmenter of frames that arrive segmented."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_transports(register):
    register("octosplat.transport.inprocess:InProcessTransport", name="inprocess")
    register("octosplat.transport.zenoh_transport:ZenohTransport", name="zenoh")
    register("octosplat.transport.ros2_transport:Ros2Transport", name="ros2")


@hookimpl
def octosplat_register_segmenters(register):
    register("octosplat.transport.upstream:UpstreamSegmenter", name="upstream")
