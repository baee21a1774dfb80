"""The ``sim`` executor: moving the camera is instantaneous in simulation, so executing a
viewpoint is rendering the scene's camera there (with the scene's pose error and sway)."""

from __future__ import annotations

import dataclasses
import logging
from typing import ClassVar, Literal

from pydantic import Field

from octosplat.core.errors import PluginError, ValidationError
from octosplat.core.interfaces import BuildContext, Executor, PluginConfig, Scene
from octosplat.core.label_noise import instance_uniforms
from octosplat.core.types import CameraIntrinsics, Frame, Viewpoint

log = logging.getLogger(__name__)


class SimExecutor(Executor):
    """Observes the scene at each viewpoint's ``T_world_cam``.

    The scene comes from the ``scene`` argument or ``context.scene`` (the pipeline's), the camera
    from ``context.intrinsics`` (or the config's size with the default field of view). The
    returned frame is the scene's frame with ``extras["viewpoint_kind"]`` added (a new frame;
    the scene's is not changed).
    """

    name: ClassVar[str] = "sim"

    class Config(PluginConfig):
        """The simulated executor."""

        type: Literal["sim"] = "sim"
        width: int = Field(640, gt=0, description="Image width when the pipeline gives no camera, pixels.")
        height: int = Field(480, gt=0, description="Image height when the pipeline gives no camera, pixels.")
        failure_probability: float = Field(
            0.0, ge=0.0, lt=1.0, description="Chance a motion fails (no frame), deterministic per attempt."
        )
        seed: int = Field(0, ge=0, description="Seed of the motion failures.")

    def __init__(
        self, config: Config, context: BuildContext | None = None, scene: Scene | None = None
    ) -> None:
        super().__init__(config, context)
        self.scene: Scene | None = scene if scene is not None else self.context.scene
        self.intrinsics: CameraIntrinsics | None = self.context.intrinsics
        self.attempts = 0
        self.failures = 0

    def state_dict(self) -> dict[str, int]:
        """Attempt and failure counters (the failure draws follow the attempt index)."""
        return {"attempts": self.attempts, "failures": self.failures}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Restore the counters from :meth:`state_dict`."""
        self.attempts, self.failures = int(state["attempts"]), int(state["failures"])

    def execute(self, viewpoint: Viewpoint) -> Frame | None:
        """Render the scene at ``viewpoint.T_world_cam``; None when the simulated motion fails.

        Raises:
            PluginError: when no scene was given.
            ValidationError: naming ``viewpoint.T_world_cam`` when the pose is malformed.
        """
        if self.scene is None:
            raise PluginError("the sim executor needs a scene (the scene argument or BuildContext.scene)")
        if not isinstance(viewpoint, Viewpoint):
            raise ValidationError("viewpoint", type(viewpoint).__name__, "a Viewpoint")
        attempt = self.attempts
        self.attempts += 1
        p = self.config.failure_probability
        if p > 0 and instance_uniforms(self.config.seed, attempt, [0], 9)[0] < p:
            self.failures += 1
            log.info("simulated motion to a %s viewpoint failed (attempt %d)", viewpoint.kind, attempt)
            return None
        if self.intrinsics is None:
            from octosplat.sim.scenes import default_intrinsics

            self.intrinsics = default_intrinsics(self.config.width, self.config.height)
        try:
            frame = self.scene.observe(self.intrinsics, viewpoint.T_world_cam)
        except ValidationError as e:
            if e.field == "T_world_cam":
                raise ValidationError("viewpoint.T_world_cam", e.value, e.expected) from None
            raise
        return dataclasses.replace(frame, extras={**frame.extras, "viewpoint_kind": viewpoint.kind})
