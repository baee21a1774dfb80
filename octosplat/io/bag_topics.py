"""Topic and frame names of a recorded bag, shared by the recorder and the replay.

Defaults follow realsense2_camera's topic layout plus OctoSplat's own segmentation topics.
"""

from __future__ import annotations

from pydantic import Field

from octosplat.core.interfaces import PluginConfig

__all__ = ["BagTopics"]


class BagTopics(PluginConfig):
    """Topic and frame names of a recorded bag (defaults follow realsense2_camera's layout)."""

    color: str = Field("/camera/color/image_raw", description="Colour image topic (sensor_msgs/Image).")
    depth: str = Field(
        "/camera/depth/image_raw", description="Depth image topic, registered to the colour image."
    )
    labels: str | None = Field("/octosplat/labels", description="Per-pixel class image topic, or None.")
    confidence: str | None = Field(
        "/octosplat/confidence", description="Per-pixel confidence topic, or None."
    )
    camera_info: str = Field("/camera/color/camera_info", description="Colour camera intrinsics topic.")
    pose: str | None = Field("/camera/pose", description="Camera pose topic (geometry_msgs/PoseStamped).")
    tf: str | None = Field("/tf", description="Dynamic transforms topic (tf2_msgs/TFMessage), for replay.")
    tf_static: str | None = Field("/tf_static", description="Static transforms topic, for replay.")
    gt_labels: str | None = Field("/octosplat/ground_truth/labels", description="Simulator true classes.")
    gt_depth: str | None = Field("/octosplat/ground_truth/depth", description="Simulator noise-free depth.")
    gt_instances: str | None = Field(
        "/octosplat/ground_truth/instances", description="Simulator instance ids."
    )
    gt_stuff: str | None = Field(
        "/octosplat/ground_truth/stuff", description="Simulator mask of amorphous surfaces (mono8, 0/1)."
    )
    gt_rgb: str | None = Field(
        "/octosplat/ground_truth/color", description="Simulator noise-free colour (rgb8)."
    )
    gt_frame_id: str | None = Field(
        "/octosplat/ground_truth/frame_id",
        description="Simulator frame index (a 1x1 32SC1 image), which its noise draws are keyed on.",
    )
    world_frame: str = Field("world", description="Frame the camera pose is expressed in.")
    camera_frame: str = Field(
        "camera_color_optical_frame", description="Camera frame name (an optical frame, REP 103)."
    )
