"""Config models of the pipeline sections the core owns: camera, mission, evaluation, output.

Plugin sections (scene, segmenter, occupancy, backbone, gains, planner, transport, executor)
come from the registry; see :mod:`octosplat.config.pipeline`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig
from octosplat.core.types import MAX_DEPTH_M, MAX_IMAGE_SIDE_PX, CameraIntrinsics
from octosplat.eval.phenotyping import PhenotypingConfig
from octosplat.eval.views import ViewMetricsConfig
from octosplat.io.bag_topics import BagTopics


class CameraConfig(PluginConfig):
    """The pinhole RGB-D camera on the arm's flange (OpenCV axes)."""

    width: int = Field(640, gt=0, le=MAX_IMAGE_SIDE_PX, description="Image width in pixels.")
    height: int = Field(480, gt=0, le=MAX_IMAGE_SIDE_PX, description="Image height in pixels.")
    hfov_deg: float = Field(
        60.0, gt=0, lt=180, description="Horizontal field of view in degrees; sets fx/fy when they are null."
    )
    fx: float | None = Field(None, gt=0, description="Focal length x in pixels (null: from hfov_deg).")
    fy: float | None = Field(None, gt=0, description="Focal length y in pixels (null: equal to fx).")
    cx: float | None = Field(None, ge=0, description="Principal point x in pixels (null: width / 2).")
    cy: float | None = Field(None, ge=0, description="Principal point y in pixels (null: height / 2).")
    max_depth: float = Field(
        3.0, gt=0, le=MAX_DEPTH_M, description="Sensor's maximum depth in metres; farther reads as missing."
    )

    @model_validator(mode="after")
    def _principal_point_inside(self) -> CameraConfig:
        if self.cx is not None and self.cx > self.width:
            raise ValueError(f"cx = {self.cx} lies outside the image width {self.width}")
        if self.cy is not None and self.cy > self.height:
            raise ValueError(f"cy = {self.cy} lies outside the image height {self.height}")
        try:
            self.intrinsics()
        except ValidationError as e:
            raise ValueError(str(e).removeprefix("intrinsics.")) from None
        return self

    def intrinsics(self) -> CameraIntrinsics:
        """The :class:`CameraIntrinsics` this section describes."""
        base = CameraIntrinsics.from_fov(self.width, self.height, self.hfov_deg)
        fx = self.fx if self.fx is not None else base.fx
        fy = self.fy if self.fy is not None else fx
        cx = self.cx if self.cx is not None else self.width / 2.0
        cy = self.cy if self.cy is not None else self.height / 2.0
        return CameraIntrinsics(self.width, self.height, fx, fy, cx, cy)


class MissionConfig(PluginConfig):
    """What one run does: which rows and waypoints, how many viewpoints, seed and device."""

    rows: list[int] | None = Field(
        None,
        description="Crop rows to map one after the other, each into a splat submap of its own that is "
        "saved to rows/row_<K>/ and dropped from memory when the robot leaves the row (the occupancy map "
        "stays one); rows of the scene (scene.rows). null: one map of the scene's waypoints.",
    )
    waypoints: list[int] | None = Field(
        None,
        description="Indices of the base waypoints to visit (null: all of the scene's, six per row); with "
        "rows, indices into each row's six.",
    )
    viewpoints_per_waypoint: int = Field(
        12, ge=1, le=10_000, description="Successful viewpoints to observe at each waypoint (the paper's 12)."
    )
    max_failures_per_waypoint: int = Field(
        12,
        ge=0,
        le=100_000,
        description="Failed motions or rejected frames tolerated at a waypoint before moving on.",
    )
    seed: int = Field(0, description="Seed of every random choice in the run.")
    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="Torch device for splatting: auto picks CUDA when present."
    )
    threads: int | None = Field(None, ge=1, description="CPU threads for torch (null: all cores).")
    parallel_mapping: bool = Field(
        True,
        description="Integrate occupancy and map splats concurrently (the paper's Parallel Mapping).",
    )

    @field_validator("rows")
    @classmethod
    def _rows_once_each(cls, rows: list[int] | None) -> list[int] | None:
        if rows is None:
            return None
        if not rows:
            raise ValueError("at least one row is needed (null maps the scene's waypoints), got []")
        twice = sorted({r for r in rows if rows.count(r) > 1})
        if twice:
            raise ValueError(f"row {twice[0]} is listed more than once, got {rows}")
        return rows


class EvalConfig(PluginConfig):
    """Evaluation against the scene's ground truth at the end of a run (simulation only).

    Whether the scene has ground truth is decided once, when the run is built: a scene has it
    when it is a :class:`~octosplat.core.interfaces.GroundTruthScene` (the simulated scenes; not
    the ``live`` scene).
    """

    enabled: Literal["auto"] | bool = Field(
        "auto",
        description="Evaluate against the scene's ground truth: auto where the scene has it (a live "
        "scene skips it), true to require it (building a run on a scene without it is an error), "
        "false never.",
    )
    threshold: float = Field(0.01, gt=0, description="Distance threshold in metres for precision/recall/F1.")
    novel_views: int = Field(
        8, ge=0, le=10_000, description="Held-out novel-view poses for PSNR/SSIM/depth L1/mIoU."
    )
    phenotyping: PhenotypingConfig = Field(
        default_factory=PhenotypingConfig,
        description="Fruit denoising and DBSCAN clustering for count and volume.",
    )
    views: ViewMetricsConfig = Field(
        default_factory=ViewMetricsConfig, description="Novel-view metric options."
    )
    coverage_curve: bool = Field(
        False,
        description="After each mapped viewpoint of a live run, record the fruit recall so far (true "
        "fruit points within threshold of a fruit Gaussian) as the timings.csv coverage column, and "
        "write coverage_curve and viewpoints_to_coverage (the first viewpoint count reaching 80% of "
        "the final value) to metrics.json (a mission over rows: the recall of the row being mapped); off "
        "by default: a KD-tree per viewpoint costs time. "
        "Needs ground truth (eval.enabled not false).",
    )

    @model_validator(mode="after")
    def _coverage_needs_evaluation(self) -> EvalConfig:
        if self.coverage_curve and self.enabled is False:
            raise ValueError("coverage_curve = true needs the ground truth: eval.enabled is false")
        return self


class OutputConfig(PluginConfig):
    """What a run writes into its folder."""

    dir: str = Field("runs/latest", description="Run folder (``--out`` overrides it).")
    checkpoint: bool = Field(True, description="Save the run state atomically after every viewpoint.")
    gaussians_ply: bool = Field(True, description="Write gaussians.ply (standard 3DGS layout).")
    report: bool = Field(True, description="Write report.md with figures.")
    record: str | None = Field(None, description="Record every observation to this rosbag2/MCAP bag path.")
    progress: bool = Field(True, description="Show a progress bar on a terminal.")


class BagConfig(PluginConfig):
    """Recorded observations (rosbag2/MCAP, standard ROS 2 messages): topics and replay options."""

    topics: BagTopics = Field(
        default_factory=BagTopics, description="Topic and frame names, for record and replay."
    )
    sync_tolerance: float = Field(
        0.015, ge=0, description="Seconds two header stamps may differ and still form one frame (replay)."
    )
    pose_source: Literal["auto", "pose", "tf"] = Field(
        "auto", description="Camera pose from the PoseStamped topic, from /tf, or whichever the bag has."
    )
    camera_frame_is_optical: bool = Field(
        True, description="False when topics.camera_frame is a body frame (x forward, z up), not optical."
    )
    sensor_noise: Literal["recorded", "resimulate"] = Field(
        "recorded",
        description="replay maps the recorded colour and depth, or (resimulate) draws them again from the "
        "recorded ground truth with the config's scene noise, as the live simulator draws them; with "
        "topics.labels null the segmenter also draws its labels again (fixed-trajectory comparisons).",
    )
    holdout_every: int | None = Field(
        None,
        ge=2,
        description="replay keeps every N-th frame out of mapping and scores the final map at those frames "
        "(PSNR, SSIM, depth L1 on confident fruit pixels, mIoU on labels with confidence > tau) in "
        "metrics.json holdout; null maps every frame.",
    )
