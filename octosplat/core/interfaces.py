"""The swappable parts of the pipeline as abstract base classes.

Each plugin class sets ``name`` (its registry name, used as ``type:`` in YAML) and ``Config``
(a :class:`PluginConfig` subclass with ``type: Literal[name]``). The pipeline builds every part
as ``cls(config, context)``. This module defines contracts only; it imports no implementation.
"""

from __future__ import annotations

import abc
import copy
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict

from octosplat.core.planning import PlanningContext
from octosplat.core.types import CameraIntrinsics, Frame, Target, Viewpoint


class PluginConfig(BaseModel):
    """Base of every component's config: unknown keys are errors (typos never pass silently)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


@dataclass
class BuildContext:
    """What a component may need beyond its own config when the pipeline builds it.

    The pipeline fills the collaborators in build order: the transport first, then the scene
    (which may observe through the transport), then the arm; every other part is built after
    all three. A part built in isolation gets None for those it is not given.

    Attributes:
        pipeline: the validated pipeline config (the whole tree), or None in isolation.
        intrinsics: the camera the pipeline observes with, or None.
        seed: the run's random seed.
        device: torch device string (``"cpu"`` or ``"cuda"``).
        out_dir: the run folder, or None.
        registry: the plugin registry, for components that build sub-components.
        transport: the run's :class:`Transport` (frames in, commands out), or None.
        scene: the run's :class:`Scene` (what executors observe), or None.
        arm: the robot arm model (:class:`octosplat.robot.model.ArmModel`), or None when the
            run does not plan (offline replay).
    """

    pipeline: Any = None
    intrinsics: CameraIntrinsics | None = None
    seed: int = 0
    device: str = "cpu"
    out_dir: Any = None
    registry: Any = None
    transport: Transport | None = None
    scene: Scene | None = None
    arm: Any = None


class Component(abc.ABC):
    """Common base: a registry name, a config model and the build signature."""

    name: ClassVar[str]
    Config: ClassVar[type[PluginConfig]]

    def __init__(self, config: PluginConfig, context: BuildContext | None = None) -> None:
        self.config = config
        self.context = context or BuildContext()

    def state_dict(self) -> dict[str, Any]:
        """Run state to checkpoint (random generators, counters); stateless parts return ``{}``."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        """Restore what :meth:`state_dict` returned."""

    # -- undoable updates (the mapper applies a frame to both maps, or to neither) ------------
    def begin_update(self) -> None:
        """Start an undoable update: everything that changes from now until :meth:`commit_update`
        or :meth:`rollback_update` can be undone. Default: a deep copy of :meth:`state_dict`
        (maps override it with something cheaper)."""
        self.__dict__["_undo_state"] = copy.deepcopy(self.state_dict())

    def commit_update(self) -> None:
        """Keep the changes since :meth:`begin_update` and forget how to undo them."""
        self.__dict__.pop("_undo_state", None)

    def rollback_update(self) -> None:
        """Undo every change since :meth:`begin_update`: the state is bit-identical to what it
        was then.

        Raises:
            RuntimeError: when no update was begun.
        """
        if "_undo_state" not in self.__dict__:
            raise RuntimeError(f"{type(self).__name__}.rollback_update without begin_update")
        self.load_state_dict(self.__dict__.pop("_undo_state"))

    def nonfinite_fields(self) -> list[str]:
        """Names of state fields that hold NaN or inf (default: none are checked)."""
        return []


# ----------------------------------------------------------------------------- segmenter


@dataclass
class Segmentation:
    """Per-pixel semantics.

    Attributes:
        labels: [H, W] int64 class id (:class:`~octosplat.core.types.SemanticClass`).
        confidence: [H, W] float32 in [0, 1].
    """

    labels: np.ndarray
    confidence: np.ndarray


class Segmenter(Component):
    """Predicts a class and a confidence per pixel from a frame's RGB image."""

    @abc.abstractmethod
    def segment(self, frame: Frame) -> Segmentation:
        """Segment ``frame`` (oracles may read ``frame.ground_truth``)."""


# ----------------------------------------------------------------------------- occupancy

UNKNOWN, FREE, OCCUPIED = -1, 0, 1
"""Voxel states, numbered as pyoctomap's ``getLabels`` numbers them."""


@dataclass
class IntegrationStats:
    """What one :meth:`OccupancyMap.integrate` call did.

    Attributes:
        points: valid depth pixels used.
        rejected_depth: pixels ignored for NaN, inf, zero or negative depth.
        out_of_range: valid pixels beyond ``max_range`` (free space only up to it).
        clipped: points outside the map's bounds that were clipped (counted, never an error).
        seconds: wall time of the call.
    """

    points: int = 0
    rejected_depth: int = 0
    out_of_range: int = 0
    clipped: int = 0
    seconds: float = 0.0


@dataclass
class RayRuns:
    """Voxels crossed by each ray up to its first occupied voxel or its range, in CSR form.

    Attributes:
        offsets: [R + 1] int64; ray ``r`` owns entries ``offsets[r]:offsets[r + 1]``.
        centers: [V, 3] float64 voxel centres, ordered from the ray origin outwards.
        state: [V] int8 UNKNOWN / FREE / OCCUPIED.
        p_occ: [V] float64 occupancy probability (0.5 for unknown voxels).
        class_probs: [V, 1 + C] float64 categorical distribution, free first then the classes.
    """

    offsets: np.ndarray
    centers: np.ndarray
    state: np.ndarray
    p_occ: np.ndarray
    class_probs: np.ndarray

    @property
    def num_rays(self) -> int:
        """Number of rays R."""
        return int(len(self.offsets) - 1)


class OccupancyMap(Component):
    """A (semantic) occupancy map: integrate frames, query states, frontiers, rays, collisions."""

    resolution: float

    @abc.abstractmethod
    def integrate(self, frame: Frame) -> IntegrationStats:
        """Insert one segmented frame (hits with their class, free space along the rays)."""

    @abc.abstractmethod
    def state(self, points: np.ndarray) -> np.ndarray:
        """[N] int8 UNKNOWN / FREE / OCCUPIED of the voxels containing ``points`` [N, 3]."""

    @abc.abstractmethod
    def class_probs(self, points: np.ndarray) -> np.ndarray:
        """[N, 1 + C] categorical distribution (free first) of the voxels containing ``points``."""

    @abc.abstractmethod
    def frontiers(self) -> np.ndarray:
        """[M, 3] frontier centroids: free voxels next to occupied and unknown ones, clustered."""

    @abc.abstractmethod
    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float) -> RayRuns:
        """Traverse rays ``origins`` [R, 3], unit ``directions`` [R, 3] up to ``max_range`` m."""

    @abc.abstractmethod
    def collides(self, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """[N] bool: a sphere of ``radius`` m at each of ``points`` [N, 3] touches occupied or
        unknown space."""

    def segment_collides(self, start: np.ndarray, end: np.ndarray, radius: float = 0.0) -> bool:
        """Whether the segment ``start`` -> ``end`` swept by a sphere touches occupied/unknown."""
        length = float(np.linalg.norm(np.asarray(end) - np.asarray(start)))
        n = max(2, int(np.ceil(length / (0.5 * self.resolution))) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts = np.asarray(start)[None] * (1 - t) + np.asarray(end)[None] * t
        return bool(self.collides(pts, radius).any())

    @abc.abstractmethod
    def occupied_points(self, label: int | None = None) -> np.ndarray:
        """[N, 3] centres of occupied voxels, optionally only those whose likeliest class is
        ``label``."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the map (numpy arrays and plain values)."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""


# ----------------------------------------------------------------------------- splatting


@dataclass
class RenderOutput:
    """What every backbone renders for a camera.

    Attributes:
        rgb: [H, W, 3] float32 colour in [0, 1].
        depth: [H, W] float32 z-depth in metres (0 where nothing is rendered).
        semantics: [H, W, C] float32 class probabilities (or scores) per pixel.
        alpha: [H, W] float32 silhouette (accumulated opacity) in [0, 1].
    """

    rgb: np.ndarray
    depth: np.ndarray
    semantics: np.ndarray
    alpha: np.ndarray


UNCERTAIN_CLASS = -1
"""Class of a Gaussian whose semantics are not decided: neither fruit nor background."""


class SplatBackbone(Component):
    """A semantic Gaussian Splatting map optimised from posed, segmented frames."""

    @abc.abstractmethod
    def add_frame(self, frame: Frame) -> int:
        """Keep ``frame`` as a keyframe and add Gaussians where it shows new surface; returns
        the number added (0 for a frame without valid depth)."""

    @abc.abstractmethod
    def optimize(self, iterations: int) -> dict[str, float]:
        """Run ``iterations`` mapping steps; returns loss statistics."""

    @abc.abstractmethod
    def render(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> RenderOutput:
        """Render colour, depth, semantics and silhouette for a camera."""

    @abc.abstractmethod
    def points(self, label: int | None = None) -> np.ndarray:
        """[N, 3] Gaussian centres, optionally only those of class ``label`` by
        :meth:`class_labels` (the rule every consumer -- targets, evaluation, reports -- uses)."""

    @abc.abstractmethod
    def class_labels(self) -> Any:
        """[N] int64 class of every Gaussian by the backbone's class rule, or
        :data:`UNCERTAIN_CLASS` where its semantics do not decide (a torch tensor or numpy array)."""

    @abc.abstractmethod
    def semantic_probs(self) -> Any:
        """[N, C] class probabilities of every Gaussian (a torch tensor or a numpy array)."""

    @property
    @abc.abstractmethod
    def num_gaussians(self) -> int:
        """Current number of Gaussians."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the map and its optimiser."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""

    @property
    def mixin_names(self) -> list[str]:
        """Registry names of the mixins composed with this backbone, in order (default: none)."""
        return []

    def export_ply(self, path: Any) -> Any:
        """Write the map to ``path`` as a .ply and return the path written, or None when the
        backbone has no .ply export (the default: nothing is written; the run folder then has
        no ``gaussians.ply``). Gaussian backbones write a standard 3DGS .ply."""
        return None


# ----------------------------------------------------------------------------- gains, planner


class GainMetric(Component):
    """Scores candidate viewpoints against an occupancy map."""

    @abc.abstractmethod
    def score(
        self,
        occupancy: OccupancyMap,
        viewpoints: Sequence[Viewpoint],
        targets: Sequence[Target] | None = None,
    ) -> np.ndarray:
        """[N] float64 gain of each viewpoint (``targets[vp.target_id]`` is its target)."""


class Planner(Component):
    """Chooses the next viewpoints to execute, given everything one planning step offers.

    The planning step builds a :class:`~octosplat.core.planning.PlanningContext` and calls
    :meth:`plan` once; the planner takes what it needs from it (the standard scored
    candidates ``ctx.candidates()``, voxel sets ``ctx.voxels(...)``, the motion check
    ``ctx.edge_ok(a, b)``, or the raw map, targets and robot to make its own candidates).
    """

    @abc.abstractmethod
    def plan(self, ctx: PlanningContext) -> list[Viewpoint]:
        """The viewpoints to execute next, in order, each with ``joints`` [6] (radians).

        The step checks the returned sequence with ``ctx.edge_ok`` from ``ctx.current`` and
        cuts it at the first motion it rejects (or at a viewpoint without valid joints);
        an empty list means nothing is worth visiting from this base pose.
        """


# ----------------------------------------------------------------------------- scene, executor


class Scene(Component):
    """A world that can be observed: a simulator, or a live robot's camera stream.

    Scenes that know their true contents declare it by deriving from :class:`GroundTruthScene`;
    the pipeline checks that once, when it builds a run (``eval.enabled``).
    """

    @abc.abstractmethod
    def observe(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """The frame a camera at ``T_world_cam`` [4, 4] (OpenCV axes to world) sees now."""

    def base_waypoints(self) -> list[np.ndarray]:
        """Mobile-base poses [4, 4] along the row, in visiting order (empty if not known)."""
        return []


class FruitGroundTruth(Protocol):
    """The true fruits of a scene's mapped area, at rest, in the world frame (metres).

    Attributes:
        points: [N, 3] float64 points uniformly covering every fruit surface.
        volumes: [F] float64 volume of each fruit, cubic metres.
        centroids: [F, 3] float64 volumetric centroid of each fruit.
        clusters: [F] int64 fruit-cluster id of each fruit (fruits of one truss share one).
        count: the number of fruits F.
    """

    points: np.ndarray
    volumes: np.ndarray
    centroids: np.ndarray
    clusters: np.ndarray

    @property
    def count(self) -> int:
        """Number of fruits F."""
        ...


class GroundTruthScene(Scene):
    """A scene that knows what it contains (a simulator): the capability end-of-run evaluation
    needs. Reconstruction and phenotyping accuracy compare against :meth:`ground_truth`; novel-view
    metrics render the map at :meth:`novel_view_poses` and compare with :meth:`observe_exact`.
    """

    @abc.abstractmethod
    def ground_truth(self) -> FruitGroundTruth:
        """The fruits of the mapped plants at rest (world frame, metres); the same object on
        every call."""

    @abc.abstractmethod
    def novel_view_poses(self, n: int, seed: int = 0) -> list[np.ndarray]:
        """Up to ``n`` held-out camera poses [4, 4] (OpenCV camera axes to world), for evaluation
        only: a pure function of the scene and ``seed``, never used for mapping.

        Raises:
            ValidationError: naming ``n`` when it is negative.
        """

    @abc.abstractmethod
    def observe_exact(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """The noise-free reference view from exactly ``T_world_cam`` [4, 4]: exact depth [H, W]
        in metres, no colour noise, no pose error, ``ground_truth`` set; it does not advance the
        scene's clock (the next :meth:`observe` is unaffected)."""


class MultiRowScene(Scene):
    """A scene of crop rows that one mission maps one after the other (``mission.rows``): the
    capability per-row submaps need, checked once when the run is built."""

    @abc.abstractmethod
    def row_ids(self) -> list[int]:
        """The numbers of the scene's mapped crop rows, in the order they stand."""

    @abc.abstractmethod
    def row_scene(self, row: int) -> Scene:
        """The scene around row ``row``: its :meth:`~Scene.base_waypoints`, and, where this scene
        is a :class:`GroundTruthScene`, a :class:`GroundTruthScene` of that row's fruits alone.
        Observing it observes this scene (one world, one clock); it holds no state of its own.

        Raises:
            ValidationError: naming ``row`` when the scene has no such row.
        """


class NoiseModelScene(Scene):
    """A scene that knows its sensor's noise model (a simulator): the capability fixed-trajectory
    comparisons need, where one recorded trajectory is mapped under several noise conditions."""

    @abc.abstractmethod
    def resimulate(self, frame: Frame) -> Frame:
        """``frame`` with its colour and depth drawn again from ``frame.ground_truth`` (noise-free
        colour and depth) with this scene's sensor noise, exactly as :meth:`observe` draws them
        for frame ``frame.frame_id``; segmentation removed, pose kept."""


class Executor(Component):
    """Moves the camera to a viewpoint and returns what it sees there."""

    @abc.abstractmethod
    def execute(self, viewpoint: Viewpoint) -> Frame | None:
        """Move to ``viewpoint`` and observe; None when the motion failed."""


class Transport(Component):
    """Moves frames in and commands out (in-process, Zenoh, ROS 2)."""

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]:
        """Frames as they arrive."""

    @abc.abstractmethod
    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str]) -> None:
        """Command the arm to a joint configuration [6], radians."""

    def close(self) -> None:
        """Release connections."""

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
