"""The ``live`` scene: the real robot's world, known only through its camera.

It has no ground truth (it is a plain :class:`~octosplat.core.interfaces.Scene`, not a
``GroundTruthScene``, so ``eval.enabled: auto`` skips the accuracy metrics and ``true`` is refused
when the run is built); it supplies the mobile base's waypoints from the config (the robot's
navigation drives between them) and observes by taking the next frame from the transport.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from octosplat.core.errors import PluginError
from octosplat.core.geometry import planar_pose
from octosplat.core.interfaces import BuildContext, PluginConfig, Scene, Transport
from octosplat.core.types import CameraIntrinsics, Frame

Waypoint = tuple[float, float, float, float]


class LiveScene(Scene):
    """A live robot: base waypoints from the config, frames from the transport (the ``transport``
    argument or ``context.transport``, which the pipeline builds before the scene)."""

    name: ClassVar[str] = "live"

    class Config(PluginConfig):
        """The row's base waypoints in the world (map) frame."""

        type: Literal["live"] = "live"
        waypoints: list[Waypoint] = Field(
            default_factory=lambda: [
                (0.25, -0.75, 0.35, 0.0),
                (1.0, -0.75, 0.35, 0.0),
                (1.75, -0.75, 0.35, 0.0),
            ],
            description="Base poses to visit in order: x, y, z (metres) and yaw (radians) in the world.",
        )
        frame_timeout: float = Field(10.0, gt=0, description="Seconds to wait for a frame when observing.")

        @field_validator("waypoints")
        @classmethod
        def _finite(cls, v: list[Waypoint]) -> list[Waypoint]:
            for i, w in enumerate(v):
                if not all(np.isfinite(w)):
                    raise ValueError(f"waypoint {i} has a non-finite value: {w}")
            return v

    def __init__(
        self,
        config: Config | None = None,
        context: BuildContext | None = None,
        transport: Transport | None = None,
    ) -> None:
        super().__init__(config or self.Config(), context)
        self.transport = transport if transport is not None else self.context.transport

    def base_waypoints(self) -> list[np.ndarray]:
        """[4, 4] base poses, yaw about world +z."""
        return [planar_pose(*w) for w in self.config.waypoints]

    def observe(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """The next frame the transport delivers (the camera is wherever the arm put it).

        Raises:
            PluginError: without a transport that offers ``next_frame`` or when none arrives in time.
        """
        transport = self.transport
        if transport is None or not hasattr(transport, "next_frame"):
            raise PluginError("the live scene observes through a transport with next_frame (zenoh or ros2)")
        frame = transport.next_frame(self.config.frame_timeout)
        if frame is None:
            raise PluginError(f"no frame arrived within {self.config.frame_timeout} s")
        return frame
