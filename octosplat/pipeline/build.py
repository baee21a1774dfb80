"""Build every component of a run from a validated pipeline config, through the registry."""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import (
    BuildContext,
    Executor,
    GainMetric,
    GroundTruthScene,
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
        truth_scene: the scene, as the :class:`GroundTruthScene` the run is evaluated against,
            or None when the run is not (``eval.enabled`` false, or ``auto`` on a scene without
            ground truth); decided once, by :func:`build_components`.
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
    truth_scene: GroundTruthScene | None = None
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


def evaluation_scene(
    enabled: bool | str, scene: Scene, scene_type: str | None = None
) -> GroundTruthScene | None:
    """The scene to evaluate against, from ``eval.enabled`` and the scene's declared capability.

    Args:
        enabled: ``eval.enabled``: ``"auto"``, True or False.
        scene: the run's scene.
        scene_type: the scene's registry name, for the error message (default: its ``name``).

    Returns:
        ``scene`` when it is a :class:`GroundTruthScene` and ``enabled`` is not False, else None.

    Raises:
        ValidationError: naming ``eval.enabled`` and the scene type when ``enabled`` is True and
            the scene has no ground truth.
    """
    if enabled is False:
        return None
    if isinstance(scene, GroundTruthScene):
        return scene
    if enabled is True:
        kind = scene_type or getattr(scene, "name", None) or type(scene).__name__
        raise ValidationError(
            "eval.enabled",
            True,
            f"auto or false for scene type {kind!r} ({type(scene).__name__}), which has no ground "
            "truth to evaluate against (it is not a GroundTruthScene)",
        )
    return None


def build_components(
    config: Any,
    out_dir: Path | None = None,
    registry: Registry | None = None,
    need_planning: bool = True,
) -> Components:
    """Instantiate every part of a run.

    The transport is built first, then the scene (which may observe through it), then the arm;
    each is put on the :class:`BuildContext` the later parts receive. Whether the run is
    evaluated against ground truth is decided right after the scene is built
    (:func:`evaluation_scene`). When a part fails to build, the transport is closed again.

    Args:
        config: a validated pipeline config (:func:`octosplat.config.load_config`).
        out_dir: the run folder.
        registry: the plugin registry (default: the installed plugins).
        need_planning: build the arm model (False for offline replay).

    Raises:
        ValidationError: naming ``eval.enabled`` when it is true and the scene has no ground truth.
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
    transport = registry.build("transport", config.transport, context)
    context.transport = transport
    try:
        return _build_rest(config, registry, context, need_planning)
    except BaseException:
        with contextlib.suppress(Exception):  # the build error is the one to report
            transport.close()
        raise


def _build_rest(config: Any, registry: Registry, context: BuildContext, need_planning: bool) -> Components:
    scene = registry.build("scene", config.scene, context)
    context.scene = scene
    truth_scene = evaluation_scene(config.eval.enabled, scene, config.scene.type)
    if truth_scene is None and config.eval.enabled == "auto":
        log.info("scene %r has no ground truth: the run is not evaluated against it", config.scene.type)
    if need_planning:
        from octosplat.robot.model import ArmModel

        context.arm = ArmModel(config.robot)
    return Components(
        scene=scene,
        intrinsics=context.intrinsics,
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
        transport=context.transport,
        arm=context.arm,
        context=context,
        truth_scene=truth_scene,
    )
