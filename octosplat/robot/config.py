"""The pipeline's ``robot:`` section: arm model, camera mounting, FK-table grid and reachability.

Only configuration lives here (no kinematics); :mod:`octosplat.robot.model` and
:mod:`octosplat.robot.reachability` read it. The pipeline adds the ``executor`` field.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator

from octosplat.core.interfaces import PluginConfig

PACKAGED_URDF = Path(__file__).with_name("data") / "lite6.urdf"
"""The xArm Lite 6 chain shipped with OctoSplat."""

Vector3 = tuple[float, float, float]


class RobotConfig(PluginConfig):
    """The arm on the mobile base, its tip camera and the discretised joint space.

    Frames: the mobile base frame is the pose a scene's waypoint gives (x forward, y left,
    z up); ``mount_*`` place the arm's ``link_base`` in it; ``hand_eye_*`` place the camera
    (OpenCV axes: z is the optical axis) in the flange frame ``link_eef``, whose z axis is the
    joint 6 axis. The optical axis must lie along joint 6, so joint 6 only rolls the image.
    """

    urdf: str | None = Field(
        None, description="URDF file of the arm (null: the packaged xArm Lite 6, robot/data/lite6.urdf)."
    )
    base_link: str = Field("link_base", description="URDF link the joint configuration refers to.")
    flange_link: str = Field("link_eef", description="URDF link of the tool flange carrying the camera.")
    hand_eye_xyz: Vector3 = Field(
        (0.0, 0.0, 0.0), description="Camera origin in the flange frame, metres (z along joint 6)."
    )
    hand_eye_rpy: Vector3 = Field(
        (0.0, 0.0, 0.0),
        description="Camera orientation in the flange frame, roll-pitch-yaw radians (URDF convention); "
        "it must keep the optical axis along the flange z axis.",
    )
    base_height: float = Field(
        0.35,
        ge=0,
        description="Height of the mobile-base frame's origin above the ground, metres (the simulated "
        "scenes put it at the arm mount, 0.35 m up).",
    )
    mount_xyz: Vector3 = Field(
        (0.0, 0.0, 0.0), description="Arm base (link_base) origin in the mobile-base frame, metres."
    )
    mount_rpy: Vector3 = Field(
        (0.0, 0.0, 0.0), description="Arm base orientation in the mobile-base frame, roll-pitch-yaw radians."
    )
    grid: list[int] = Field(
        [24, 21, 21, 12, 15],
        description="Grid points per joint for joints 1-5 of the FK table (joint 6 is free: it rolls "
        "the camera about its optical axis). Joints spanning a full turn are sampled over one turn.",
    )
    cache_dir: str | None = Field(
        None,
        description="Folder of the cached FK tables (null: $OCTOSPLAT_CACHE/fk or ~/.cache/octosplat/fk).",
    )
    direction_weight: float = Field(
        0.3,
        gt=0,
        description="Metres per unit of viewing-direction difference in the nearest-pose search "
        "(about the viewing distance: an angle error then counts like the shift it causes at the target).",
    )
    neighbours: int = Field(
        8,
        ge=1,
        description="Nearest table poses considered per candidate; ties go to the smallest joint motion.",
    )
    joint_motion_weight: float = Field(
        0.01,
        ge=0,
        description="Metres per radian of joint motion added when choosing among near table poses.",
    )
    max_position_error: float = Field(
        0.10,
        gt=0,
        description="A candidate farther than this (metres) from its nearest reachable pose is dropped.",
    )
    max_angle_error_deg: float = Field(
        30.0,
        gt=0,
        le=180,
        description="A candidate whose viewing direction is off by more than this is dropped.",
    )
    min_height: float = Field(
        0.05,
        description="Elbow, wrist, flange and camera stay this far above the base plate (link_base z=0), m.",
    )
    column_radius: float = Field(
        0.06,
        ge=0,
        description="Radius of the base column (about link_base z) that wrist, flange and camera avoid, m.",
    )
    column_height: float = Field(
        0.30, ge=0, description="Height of that column above the base plate, metres."
    )
    link_clearance: float = Field(
        0.08,
        ge=0,
        description="Flange and camera keep this distance from the upper arm (shoulder to elbow), metres.",
    )

    @field_validator("grid")
    @classmethod
    def _grid_counts(cls, v: list[int]) -> list[int]:
        if len(v) != 5 or any(n < 1 for n in v):
            raise ValueError(f"grid needs 5 positive counts (joints 1-5), got {v}")
        return v

    def urdf_path(self) -> Path:
        """The URDF file to load."""
        return Path(self.urdf) if self.urdf else PACKAGED_URDF
