"""The embedded simulated scenes (``greenhouse``, ``lab``, ``greenhouse_pots``): a camera that
can be put anywhere, mobile-base waypoints, held-out novel views and the fruit ground truth.

A scene renders noise-free images and then applies the sensor models of
:mod:`octosplat.sim.noise`, plant sway and camera pose error as configured; everything is a
function of the config (seed included) and of the frame's running index. Segmentation is not
done here: a frame carries ``ground_truth`` and no labels, and a segmenter fills them in.

World frame: z up, metres; the (first) mapped row runs along +x on y = 0 starting at x = 0,
further rows of a greenhouse of several rows at +y, the ground is z = 0. Mobile-base poses use
x forward, y left, z up with the origin at the arm mount.
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at, planar_pose
from octosplat.core.interfaces import (
    BuildContext,
    GroundTruthScene,
    MultiRowScene,
    NoiseModelScene,
    PluginConfig,
)
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth, check_rigid
from octosplat.sim import layouts
from octosplat.sim.meshing import axis_angle
from octosplat.sim.noise import DepthNoiseConfig, frame_rng, stereo_depth
from octosplat.sim.render import Renderer
from octosplat.sim.world import FruitTruth, join_truths

STUFF_KINDS = {"ground", "wall"}
"""Instance kinds that are amorphous background surfaces, not objects a segmenter would mask."""

log = logging.getLogger(__name__)

DEFAULT_HFOV_DEG = 69.4
"""Horizontal field of view of the default camera (a D435-class colour camera), degrees."""


def default_intrinsics(
    width: int = 640, height: int = 480, hfov_deg: float = DEFAULT_HFOV_DEG
) -> CameraIntrinsics:
    """The simulator's default pinhole camera: square pixels, centred principal point.

    Raises:
        ValidationError: naming ``intrinsics.width`` / ``intrinsics.height`` for a size <= 0.
    """
    if not 1.0 < hfov_deg < 179.0:
        raise ValidationError("hfov_deg", hfov_deg, "a horizontal field of view in (1, 179) degrees")
    return CameraIntrinsics.from_fov(width, height, hfov_deg)


class SwayConfig(PluginConfig):
    """Wind-induced plant motion between frames."""

    amplitude: float = Field(
        0.0, ge=0.0, le=0.2, description="Peak horizontal displacement of a plant's top, metres (0: no wind)."
    )
    period: float = Field(3.0, gt=0.0, description="Period of the main sway oscillation, seconds.")
    frame_interval: float = Field(
        1.0, gt=0.0, description="Simulated time between two observations, seconds."
    )


class PoseErrorConfig(PluginConfig):
    """Error between the reported and the true camera pose (localisation and kinematics)."""

    translation_std: float = Field(
        0.0, ge=0.0, le=0.5, description="Std of the position error per axis, metres."
    )
    rotation_std_deg: float = Field(
        0.0, ge=0.0, le=20.0, description="Std of the orientation error per axis, degrees."
    )


class SimSceneConfig(PluginConfig):
    """Options every simulated scene shares."""

    seed: int = Field(0, ge=0, description="Seed of plant models, textures and every noise draw.")
    depth_noise: DepthNoiseConfig = Field(
        default_factory=DepthNoiseConfig,
        description="Stereo-like depth noise (switch it off with enabled: false).",
    )
    rgb_noise: float = Field(
        0.01, ge=0.0, le=0.2, description="Std of the per-pixel colour noise on a 0-1 scale."
    )
    sway: SwayConfig = Field(
        default_factory=SwayConfig, description="Wind-induced plant sway between frames."
    )
    pose_error: PoseErrorConfig = Field(
        default_factory=PoseErrorConfig, description="Camera pose error (frames report the commanded pose)."
    )
    base_height: float = Field(
        0.35, ge=0.0, le=2.0, description="Height of the arm mount above the ground, metres."
    )
    waypoint_offset: float = Field(
        0.75,
        gt=0.0,
        le=3.0,
        description="Distance from the outermost plant line to the base waypoints, metres.",
    )
    fruit_point_spacing: float = Field(
        0.002, gt=0.0, le=0.02, description="Mean spacing of the ground-truth fruit surface points, metres."
    )
    sun_elevation_deg: float | None = Field(
        None, ge=0.0, le=90.0, description="Sun elevation, degrees (None: the scene's own lighting)."
    )
    sun_azimuth_deg: float | None = Field(
        None, description="Sun azimuth from +x towards +y, degrees (None: the scene's own lighting)."
    )
    renderer: Literal["raster", "raycast"] = Field(
        "raster",
        description="Visibility pass of the camera: raster (compiled z-buffer rasteriser) or raycast "
        "(Open3D's ray cast, the reference); the two differ only in a few pixels on object edges.",
    )


@dataclass(frozen=True)
class RowPrior:
    """What a grower knows about a row before mapping it (for bootstrap viewpoints).

    Attributes:
        start: [3] start of the row's centre line on the ground, metres.
        end: [3] end of it, metres.
        half_width: distance from the centre line to the outer plant stems, metres.
        plant_height: mean plant height above the ground, metres.
    """

    start: np.ndarray
    end: np.ndarray
    half_width: float
    plant_height: float


class SimScene(GroundTruthScene, NoiseModelScene, MultiRowScene):
    """A simulated scene: geometry built on construction (about a second), observed many times.

    It declares the ground-truth capability (:class:`~octosplat.core.interfaces.GroundTruthScene`):
    fruit ground truth, held-out novel-view poses and exact reference views; and the crop-row
    capability (:class:`~octosplat.core.interfaces.MultiRowScene`): waypoints, row prior, truth
    and novel views of each mapped row (the lab and the potted greenhouse are one row, number 1).
    """

    Config: ClassVar[type[SimSceneConfig]]

    def __init__(self, config: SimSceneConfig, context: BuildContext | None = None) -> None:
        super().__init__(config, context)
        t0 = time.perf_counter()
        self.layout = self._layout()
        sun = {"sun_elevation_deg": config.sun_elevation_deg, "sun_azimuth_deg": config.sun_azimuth_deg}
        light = dataclasses.replace(self.layout.lighting, **{k: v for k, v in sun.items() if v is not None})
        self.mesh = self.layout.world.build()
        self.renderer = Renderer(self.mesh, light, seed=config.seed, backend=config.renderer)
        self._rest_vertices = self.mesh.vertices
        self._swayed = False
        self._truth: FruitTruth | None = None
        self._row_truths: dict[int, FruitTruth] = {}
        self.frames_observed = 0
        self._stuff_ids: np.ndarray | None = None
        log.info(
            "%s scene built in %.2f s: %d triangles, %d instances",
            self.name,
            time.perf_counter() - t0,
            len(self.mesh.triangles),
            self.mesh.num_instances,
        )

    @classmethod
    def create(cls, **options: Any) -> SimScene:
        """Build the scene from keyword options (validated by its ``Config``)."""
        return cls(cls.Config(**options))

    @abc.abstractmethod
    def _layout(self) -> layouts.Layout:
        """Place the scene's objects."""

    # -- observing -----------------------------------------------------------------------------
    def observe(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """The frame a camera at ``T_world_cam`` [4, 4] (OpenCV axes) sees now.

        Advances the scene's clock by one frame (plant sway), renders from the true camera pose
        (the commanded pose with the configured pose error; the frame reports the commanded one,
        ``extras["T_world_cam_true"]`` the true one) and applies colour and depth noise. A pose
        that sees nothing gives a frame without valid depth and a logged warning.

        Raises:
            ValidationError: naming ``intrinsics`` or ``T_world_cam`` when malformed.
        """
        if not isinstance(intrinsics, CameraIntrinsics):
            raise ValidationError("intrinsics", type(intrinsics).__name__, "a CameraIntrinsics")
        T_cmd = check_rigid(T_world_cam, "T_world_cam")
        frame_id = self.frames_observed
        self.frames_observed += 1
        cfg = self.config
        self._set_sway(frame_id)
        T_true = self._perturbed(T_cmd, frame_id)
        res = self.renderer.render(intrinsics, T_true)
        rgb, depth = self.sensor_noise(res.rgb, res.depth, intrinsics, frame_id)
        if not np.any(res.depth > 0):
            log.warning(
                "%s frame %d: the camera at %s sees no surface", self.name, frame_id, T_cmd[:3, 3].round(3)
            )
        return Frame(
            rgb=rgb,
            depth=depth,
            intrinsics=intrinsics,
            T_world_cam=T_cmd,
            timestamp=frame_id * cfg.sway.frame_interval,
            ground_truth=self._ground_truth(res),
            frame_id=frame_id,
            extras={"T_world_cam_true": T_true, "scene": self.name},
        )

    def sensor_noise(
        self, rgb: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, frame_id: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The camera's noisy colour [H, W, 3] uint8 and depth [H, W] float32 (metres, 0 = no
        measurement) from the noise-free ``rgb`` and ``depth`` of frame ``frame_id``.

        A pure function of its arguments and the scene's noise config and seed: the same frame
        gets the same noise live and when a recording is mapped again
        (:meth:`resimulate`).
        """
        cfg = self.config
        noisy_rgb = (
            _rgb_noise(rgb, cfg.rgb_noise, frame_rng(cfg.seed, frame_id, 1)) if cfg.rgb_noise > 0 else rgb
        )
        noisy_depth = stereo_depth(depth, rgb, intrinsics, cfg.depth_noise, frame_rng(cfg.seed, frame_id, 2))
        return noisy_rgb, noisy_depth

    def resimulate(self, frame: Frame) -> Frame:
        """``frame`` with its colour and depth drawn again from its ground truth with this scene's
        sensor noise (:meth:`sensor_noise`), and without segmentation, so a recorded trajectory
        can be mapped under any noise condition exactly as the live simulator would have seen it.

        Raises:
            ValidationError: naming ``frame.ground_truth`` when the frame lacks the noise-free
                colour and depth.
        """
        gt = frame.ground_truth
        if gt is None or gt.rgb is None:
            raise ValidationError(
                "frame.ground_truth.rgb",
                None if gt is None else "missing",
                "a recording with the simulator's noise-free colour and depth (record with --record)",
            )
        rgb, depth = self.sensor_noise(gt.rgb, gt.depth, frame.intrinsics, frame.frame_id)
        return dataclasses.replace(frame, rgb=rgb, depth=depth, labels=None, confidence=None)

    def _ground_truth(self, res: Any) -> GroundTruth:
        """The noise-free annotations of a render result."""
        return GroundTruth(
            labels=res.labels,
            instances=res.instances,
            depth=res.depth,
            stuff=self._stuff(res.instances),
            rgb=res.rgb,
        )

    def _stuff(self, instances: np.ndarray) -> np.ndarray:
        """[H, W] bool: pixels of amorphous surfaces (ground, walls) that a segmenter outputs no
        object mask for, as opposed to objects (fruits, leaves, stems, pots)."""
        if self._stuff_ids is None:
            kinds = self.mesh.instance_kind
            self._stuff_ids = np.array([k in STUFF_KINDS for k in kinds] + [False], dtype=bool)
        return self._stuff_ids[np.where(instances >= 0, instances, len(self._stuff_ids) - 1)]

    def observe_exact(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """The noise-free view of the scene at rest from exactly ``T_world_cam`` (for evaluating
        novel views): exact depth, no colour noise, no pose error; the clock does not advance and
        the frame's id is -1."""
        if not isinstance(intrinsics, CameraIntrinsics):
            raise ValidationError("intrinsics", type(intrinsics).__name__, "a CameraIntrinsics")
        T = check_rigid(T_world_cam, "T_world_cam")
        if self._swayed:
            self.renderer.set_vertices(self._rest_vertices)
            self._swayed = False
        res = self.renderer.render(intrinsics, T)
        return Frame(
            rgb=res.rgb,
            depth=res.depth.copy(),
            intrinsics=intrinsics,
            T_world_cam=T,
            ground_truth=self._ground_truth(res),
            frame_id=-1,
            extras={"T_world_cam_true": T, "scene": self.name},
        )

    def reset(self) -> None:
        """Restart the clock: the next observation is frame 0 again, plants at rest."""
        self.frames_observed = 0
        if self._swayed:
            self.renderer.set_vertices(self._rest_vertices)
            self._swayed = False

    def state_dict(self) -> dict[str, Any]:
        """The scene's clock (everything else follows from the config)."""
        return {"frames_observed": self.frames_observed}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore the clock from :meth:`state_dict`."""
        self.reset()
        self.frames_observed = int(state["frames_observed"])

    def _perturbed(self, T: np.ndarray, frame_id: int) -> np.ndarray:
        pe = self.config.pose_error
        if pe.translation_std == 0 and pe.rotation_std_deg == 0:
            return T
        rng = frame_rng(self.config.seed, frame_id, 3)
        delta = np.eye(4)
        rot = rng.normal(scale=np.deg2rad(pe.rotation_std_deg), size=3)
        angle = float(np.linalg.norm(rot))
        if angle > 0:
            delta[:3, :3] = axis_angle(rot[None] / angle, [angle])[0]
        delta[:3, 3] = rng.normal(scale=pe.translation_std, size=3)
        return T @ delta

    def _set_sway(self, frame_id: int) -> None:
        sw = self.config.sway
        if sw.amplitude == 0:
            return
        t = frame_id * sw.frame_interval
        m = self.mesh
        n_plants = int(m.vertex_plant.max()) + 1
        rng = np.random.default_rng([self.config.seed, 41])
        heading = rng.uniform(0, 2 * np.pi, n_plants)
        ph = rng.uniform(0, 2 * np.pi, (n_plants, 4))
        w = 2 * np.pi / sw.period
        along = 0.75 * np.sin(w * t + ph[:, 0]) + 0.25 * np.sin(2.7 * w * t + ph[:, 1])
        across = 0.35 * (0.7 * np.sin(1.3 * w * t + ph[:, 2]) + 0.3 * np.sin(3.1 * w * t + ph[:, 3]))
        disp = np.zeros((n_plants + 1, 3))  # row 0: fixtures (vertex_plant -1)
        disp[1:, 0] = sw.amplitude * (along * np.cos(heading) - across * np.sin(heading))
        disp[1:, 1] = sw.amplitude * (along * np.sin(heading) + across * np.cos(heading))
        bend = (m.vertex_height.astype(np.float64) ** 2)[:, None]
        verts = self._rest_vertices + (disp[m.vertex_plant + 1] * bend).astype(np.float32)
        self.renderer.set_vertices(verts)
        self._swayed = True

    # -- robot and evaluation ------------------------------------------------------------------
    def row_ids(self) -> list[int]:
        """The numbers of the mapped rows, in the order they stand along +y."""
        return [span.row for span in self.layout.rows]

    def row_span(self, row: int | None = None) -> layouts.RowSpan:
        """Where row ``row`` stands (None: the first mapped row).

        Raises:
            ValidationError: naming ``row`` when the scene has no such row.
        """
        if row is None:
            return self.layout.rows[0]
        for span in self.layout.rows:
            if span.row == row:
                return span
        raise ValidationError("row", row, f"a row of the scene (rows {self.row_ids()})")

    def row_scene(self, row: int) -> SimRowScene:
        """The scene around row ``row`` (:class:`SimRowScene`).

        Raises:
            ValidationError: naming ``row`` when the scene has no such row.
        """
        return SimRowScene(self, self.row_span(row).row)

    def row_prior(self, row: int | None = None) -> RowPrior:
        """A mapped row's centre line, half width and mean plant height (None: the first row's)."""
        span = self.row_span(row)
        return RowPrior(span.start.copy(), span.end.copy(), span.half_width, span.plant_height)

    def base_waypoints(self, row: int | None = None) -> list[np.ndarray]:
        """Six mobile-base poses [4, 4] per row: three along the row's -y side driving +x, then three
        along its +y side driving -x (the robot turns at the row's end). Base axes: x forward, y
        left (towards the row), z up; origin at the arm mount, ``base_height`` above the ground.

        Args:
            row: the row's six (None: every mapped row's, row after row).
        """
        spans = self.layout.rows if row is None else [self.row_span(row)]
        return [T for span in spans for T in self._row_waypoints(span)]

    def _row_waypoints(self, span: layouts.RowSpan) -> list[np.ndarray]:
        cfg = self.config
        x0, x1 = float(span.start[0]), float(span.end[0])
        xs = x0 + (x1 - x0) * (np.arange(3) + 0.5) / 3.0
        off = span.half_width + cfg.waypoint_offset
        poses = []
        for side, yaw, order in ((-1.0, 0.0, xs), (1.0, np.pi, xs[::-1])):
            for x in order:
                poses.append(planar_pose(x, side * off + float(span.start[1]), cfg.base_height, yaw))
        return poses

    def ground_truth(self, row: int | None = None) -> FruitTruth:
        """Fruit surface points, volumes, centroids, clusters and count of the mapped plants
        (rest pose), computed once.

        Args:
            row: the fruits of this row alone (None: of every mapped row; with several rows, the
                rows' own truths joined in row order).
        """
        if len(self.layout.rows) == 1 and (row is None or self.row_span(row) is self.layout.rows[0]):
            if self._truth is None:
                self._truth = self.layout.world.fruit_truth(self.config.fruit_point_spacing)
            return self._truth
        if row is None:
            if self._truth is None:
                self._truth = join_truths([self.ground_truth(r) for r in self.row_ids()])
            return self._truth
        span = self.row_span(row)
        if span.row not in self._row_truths:
            self._row_truths[span.row] = self.layout.world.fruit_truth(
                self.config.fruit_point_spacing, plants=span.plants
            )
        return self._row_truths[span.row]

    def novel_view_poses(self, n: int, seed: int = 0, row: int | None = None) -> list[np.ndarray]:
        """``n`` held-out camera poses [4, 4] (OpenCV axes) aimed at fruit clusters from 0.3-0.5 m.

        Each pose looks at a random fruit cluster's centroid from the aisle side (azimuth within
        70 degrees of the row normal, elevation -20 to 45 degrees) and keeps 5 cm clear of every
        surface. They come from their own random stream (scene seed, ``seed``) and are meant for
        evaluation only, never for mapping.

        Args:
            row: aim at this row's fruit clusters alone (None: at every mapped row's).

        Raises:
            ValidationError: naming ``n`` when it is negative, ``row`` when there is no such row.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValidationError("n", n, "a number of poses >= 0")
        truth = self.ground_truth(row)
        if truth.count == 0 or n == 0:
            if n:
                log.warning("%s: no fruit to aim novel views at", self.name)
            return []
        ids = np.unique(truth.clusters)
        centres = np.stack([truth.centroids[truth.clusters == c].mean(axis=0) for c in ids])
        # the row of each cluster: its centre line's y and its half width
        plant_span = {p: span for span in self.layout.rows for p in span.plants}
        spans = [plant_span[int(truth.plants[truth.clusters == c][0])] for c in ids]
        mid_ys = [float(span.start[1]) for span in spans]
        halves = [span.half_width for span in spans]
        rng = np.random.default_rng([self.config.seed, int(seed), 77])
        poses: list[np.ndarray] = []
        for _ in range(400 * n):
            if len(poses) == n:
                break
            k = rng.integers(len(centres))
            c = centres[k]
            side = 1.0 if rng.random() < 0.5 else -1.0
            az = np.pi / 2 * side + rng.uniform(-1.22, 1.22)  # around +-y
            el = rng.uniform(np.deg2rad(-20.0), np.deg2rad(45.0))
            r = rng.uniform(0.3, 0.5)
            eye = c + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            if not 0.15 <= eye[2] <= 1.8 or (eye[1] - mid_ys[k]) * side < halves[k] + 0.05:
                continue
            clear = self.renderer.raycasting_scene.compute_distance(
                np.asarray(eye[None], np.float32)
            ).numpy()[0]
            if clear < 0.05:
                continue
            poses.append(look_at(eye, c))
        if len(poses) < n:
            log.warning("%s: found %d of %d clear novel views", self.name, len(poses), n)
        return poses


class SimRowScene(GroundTruthScene, NoiseModelScene):
    """One mapped row of a :class:`SimScene`: that row's waypoints, row prior, fruit truth and
    novel views; observing it observes the whole scene (one world, one clock, whose state the
    whole scene keeps).

    Args:
        scene: the simulated scene.
        row: the number of one of its rows.
    """

    name: ClassVar[str] = "sim_row"

    def __init__(self, scene: SimScene, row: int) -> None:
        super().__init__(scene.config, scene.context)
        self.scene = scene
        self.row = int(row)

    def observe(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """:meth:`SimScene.observe` of the whole scene."""
        return self.scene.observe(intrinsics, T_world_cam)

    def observe_exact(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> Frame:
        """:meth:`SimScene.observe_exact` of the whole scene."""
        return self.scene.observe_exact(intrinsics, T_world_cam)

    def resimulate(self, frame: Frame) -> Frame:
        """:meth:`SimScene.resimulate` of the whole scene."""
        return self.scene.resimulate(frame)

    def base_waypoints(self) -> list[np.ndarray]:
        """The row's six base waypoints."""
        return self.scene.base_waypoints(self.row)

    def row_prior(self) -> RowPrior:
        """The row's centre line, half width and mean plant height."""
        return self.scene.row_prior(self.row)

    def ground_truth(self) -> FruitTruth:
        """The fruits of this row alone."""
        return self.scene.ground_truth(self.row)

    def novel_view_poses(self, n: int, seed: int = 0) -> list[np.ndarray]:
        """Held-out poses aimed at this row's fruit clusters (:meth:`SimScene.novel_view_poses`)."""
        return self.scene.novel_view_poses(n, seed, row=self.row)


def _rgb_noise(rgb: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """``rgb`` [H, W, 3] uint8 with additive Gaussian noise of ``std`` (0-1 scale), clipped."""
    noise = rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(255.0 * std)
    return np.clip(rgb.astype(np.float32) + noise, 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- the scenes


class GreenhouseScene(SimScene):
    """One of the paper's 30 simulated greenhouse rows, or several rows side by side (``rows``):
    rows 1-2 and 3-4 are two bell-pepper variants, rows 5-6 tomatoes in tight clusters; replicas
    turn every plant at random."""

    name: ClassVar[str] = "greenhouse"

    class Config(SimSceneConfig):
        """A simulated greenhouse crop row."""

        type: Literal["greenhouse"] = "greenhouse"
        row: int = Field(1, ge=1, le=layouts.NUM_ROWS, description="Crop row 1-6 (rows 5-6 are tomatoes).")
        rows: list[int] | None = Field(
            None,
            description="Crop rows placed side by side, row_spacing apart along +y, the first on y = 0 "
            "(null: the single row `row`; when set, `row` is not used).",
        )
        replica: int = Field(
            1, ge=1, le=layouts.NUM_REPLICAS, description="Replica 1-5 (plant orientations)."
        )
        plant_spacing: float = Field(
            0.5, gt=0.1, le=2.0, description="Distance between plants along the row, m."
        )
        row_spacing: float = Field(
            2.0,
            ge=1.2,
            le=6.0,
            description="Distance to the neighbouring rows (beyond the mapping range), m.",
        )
        neighbour_rows: bool = Field(True, description="Place the neighbouring rows (background).")

        @field_validator("rows")
        @classmethod
        def _known_rows(cls, rows: list[int] | None) -> list[int] | None:
            return None if rows is None else layouts.check_greenhouse_rows(rows)

    def _layout(self) -> layouts.Layout:
        c = self.config
        if c.rows is not None:
            return layouts.greenhouse_rows(
                c.rows, c.replica, c.seed, c.plant_spacing, c.row_spacing, c.neighbour_rows
            )
        return layouts.greenhouse_row(
            c.row, c.replica, c.seed, c.plant_spacing, c.row_spacing, c.neighbour_rows
        )


class LabScene(SimScene):
    """The lab: four synthetic plants bearing bell peppers and limes, 0.5 m apart, in a room."""

    name: ClassVar[str] = "lab"

    class Config(SimSceneConfig):
        """The simulated lab."""

        type: Literal["lab"] = "lab"
        replica: int = Field(1, ge=1, le=10, description="Scene 1-10 (plant orientations).")
        plant_spacing: float = Field(0.5, gt=0.1, le=2.0, description="Distance between plants, m.")
        pose_error: PoseErrorConfig = Field(
            default_factory=lambda: PoseErrorConfig(translation_std=0.003, rotation_std_deg=0.3),
            description="Camera pose error (visual odometry + arm kinematics in the lab).",
        )

    def _layout(self) -> layouts.Layout:
        return layouts.lab(self.config.replica, self.config.seed, self.config.plant_spacing)


class GreenhousePotsScene(SimScene):
    """The real greenhouse's setup: eight potted bell peppers with green, red and yellow fruits
    in two rows of four, with wind sway and pose error by default."""

    name: ClassVar[str] = "greenhouse_pots"

    class Config(SimSceneConfig):
        """The simulated potted-pepper greenhouse."""

        type: Literal["greenhouse_pots"] = "greenhouse_pots"
        replica: int = Field(1, ge=1, le=10, description="Scene 1-10 (plant orientations).")
        plant_spacing: float = Field(0.5, gt=0.1, le=2.0, description="Distance between plants in a row, m.")
        row_gap: float = Field(0.5, gt=0.1, le=2.0, description="Distance between the two rows of pots, m.")
        sway: SwayConfig = Field(
            default_factory=lambda: SwayConfig(amplitude=0.01),
            description="Wind-induced plant sway between frames.",
        )
        pose_error: PoseErrorConfig = Field(
            default_factory=lambda: PoseErrorConfig(translation_std=0.005, rotation_std_deg=0.5),
            description="Camera pose error (ZED SLAM + arm kinematics).",
        )

    def _layout(self) -> layouts.Layout:
        c = self.config
        return layouts.greenhouse_pots(c.replica, c.seed, c.plant_spacing, c.row_gap)


SCENES: dict[str, type[SimScene]] = {c.name: c for c in (GreenhouseScene, LabScene, GreenhousePotsScene)}
"""The simulated scenes by registry name."""
