"""Build every component of a run from a validated pipeline config, through the registry."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from octosplat.core.interfaces import (
    BuildContext,
    Executor,
    GainMetric,
    OccupancyMap,
    Planner,
    Scene,
    Segmenter,
    SplatBackbone,
    Transport,
)
from octosplat.core.types import CameraIntrinsics
from octosplat.plugins import Registry, get_registry

log = logging.getLogger(__name__)


def resolve_device(name: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a CUDA device, else ``cpu``."""
    if name != "auto":
        return name
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


@dataclass
class Components:
    """The parts of one run, built from its config.

    Attributes:
        scene: what is observed (a simulator, or a live robot's world).
        intrinsics: the camera the run observes with.
        segmenter: per-pixel classes and confidence.
        occupancy: the (low-resolution) semantic occupancy map.
        backbone: the semantic Gaussian Splatting map, or None for occupancy-only mapping.
        gains: ``{"exploration": ..., "exploitation": ...}``.
        planner: chooses the viewpoints to execute.
        executor: moves the camera and returns what it sees.
        transport: frames in and commands out.
        arm: the robot arm model (:class:`octosplat.robot.model.ArmModel`).
        table: the arm's reachable camera poses
            (:class:`octosplat.robot.reachability.ReachabilityTable`), built lazily.
        context: the build context shared by all parts.
    """

    scene: Scene
    intrinsics: CameraIntrinsics
    segmenter: Segmenter
    occupancy: OccupancyMap
    backbone: SplatBackbone | None
    gains: dict[str, GainMetric]
    planner: Planner
    executor: Executor
    transport: Transport
    arm: Any
    context: BuildContext
    _table: Any = None

    @property
    def table(self) -> Any:
        """The reachability table (loaded from the cache or built on first use)."""
        if self._table is None:
            from octosplat.robot.reachability import ReachabilityTable

            self._table = ReachabilityTable.load_or_build(self.arm, self.arm.config.cache_dir)
        return self._table

    def stateful(self) -> dict[str, Any]:
        """Components whose ``state_dict`` belongs in a checkpoint, by section name."""
        parts: dict[str, Any] = {
            "scene": self.scene,
            "segmenter": self.segmenter,
            "occupancy": self.occupancy,
            "planner": self.planner,
            "executor": self.executor,
            "gains.exploration": self.gains["exploration"],
            "gains.exploitation": self.gains["exploitation"],
        }
        if self.backbone is not None:
            parts["backbone"] = self.backbone
        return parts


def build_components(
    config: Any,
    out_dir: Path | None = None,
    registry: Registry | None = None,
    need_planning: bool = True,
) -> Components:
    """Instantiate every part of a run.

    Args:
        config: a validated pipeline config (:func:`octosplat.config.load_config`).
        out_dir: the run folder.
        registry: the plugin registry (default: the installed plugins).
        need_planning: build the arm model (False for offline replay).
    """
    registry = registry or get_registry()
    intrinsics = config.camera.intrinsics()
    context = BuildContext(
        pipeline=config,
        intrinsics=intrinsics,
        seed=config.mission.seed,
        device=resolve_device(config.mission.device),
        out_dir=out_dir,
        registry=registry,
    )
    scene = registry.build("scene", config.scene, context)
    context.shared["scene"] = scene
    transport = registry.build("transport", config.transport, context)
    context.shared["transport"] = transport
    arm = None
    if need_planning:
        from octosplat.robot.model import ArmModel

        arm = ArmModel(config.robot)
        context.shared["arm"] = arm
    comps = Components(
        scene=scene,
        intrinsics=intrinsics,
        segmenter=registry.build("segmenter", config.segmenter, context),
        occupancy=registry.build("occupancy", config.occupancy, context),
        backbone=registry.build("backbone", config.backbone, context)
        if config.backbone is not None
        else None,
        gains={
            "exploration": registry.build("gain", config.gains.exploration, context),
            "exploitation": registry.build("gain", config.gains.exploitation, context),
        },
        planner=registry.build("planner", config.planner, context),
        executor=registry.build("executor", config.robot.executor, context),
        transport=transport,
        arm=arm,
        context=context,
    )
    return comps
