"""What a planner is given for one planning step: :class:`PlanningContext`.

The context carries the step's inputs (map, targets, where the arm is, the robot, the gain
metrics, the ``sampler:`` section, the camera) and three services the planning package supplies:
the standard scored candidates, per-viewpoint voxel sets and the collision check of a joint
motion. A planner uses what it needs; nothing is computed until it asks. Contract only: this
module imports no implementation (the robot and sampler types are named in the docstrings).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from octosplat.core.types import CameraIntrinsics, Target, Viewpoint

if TYPE_CHECKING:
    from octosplat.core.interfaces import GainMetric, OccupancyMap

JointsLike = Viewpoint | np.ndarray | Sequence[float]
"""A joint configuration: [6] or [E, 6] radians (arm frame), or a :class:`Viewpoint` with ``joints``."""

EdgeCheck = Callable[[JointsLike, JointsLike], "bool | np.ndarray"]
"""``edge_ok(a, b)``: whether the arm may move from ``a`` to ``b`` (see :attr:`PlanningContext.edge_ok`)."""


@dataclass(eq=False)
class PlanningContext:
    """The inputs and services of one planning step, handed to :meth:`Planner.plan`.

    Frames and units: world coordinates in metres; camera poses ``T_world_cam`` [4, 4] map
    OpenCV camera axes (x right, y down, z forward) to the world; joint configurations are [6]
    float64 radians of the arm relative to the mobile base at ``T_world_base``.

    Attributes:
        occupancy: the low-resolution occupancy map of the step (read it, never integrate
            into it; the collision checks and gains use its state at the time of the call).
        current: the arm's viewpoint now (``kind="current"``; ``joints`` set unless the arm's
            configuration is unknown, ``T_world_base`` set).
        T_world_base: [4, 4] float64 pose of the mobile base for this step (the joints of every
            viewpoint refer to it).
        targets: fruit targets (clusters of fruit Gaussians or voxels) in the world frame;
            exploitation viewpoints look at ``targets[vp.target_id]``.
        arm: the arm model (:class:`octosplat.robot.model.ArmModel`): forward kinematics
            (``camera_pose_world(q, T_world_base)``), joint limits, collision points.
        table: the reachability table (:class:`octosplat.robot.reachability.ReachabilityTable`)
            of ``arm``: reachable camera poses on the joint grid and the projection of wished
            poses onto them (``project_viewpoints``).
        gains: the gain metrics by candidate category, ``{"exploration": ..., "exploitation":
            ...}`` (:class:`GainMetric`); exploration covers the ``exploration`` and ``bootstrap``
            kinds.
        sampler: the validated ``sampler:`` section
            (:class:`octosplat.planning.sampling.SamplerConfig`): sphere sampling, bootstrap
            plane, near-duplicate merging, ``collision`` filtering and ``top_k``.
        intrinsics: the camera the pipeline observes with, or None (the voxel sets then use
            a 640x480 camera with a 60 deg horizontal field of view).
        candidates: ``candidates() -> list[Viewpoint]``: the standard candidates of the step,
            best first: sampled around fruit targets, frontiers and the row prior, projected
            onto reachable joint configurations, near duplicates merged, kept only when the arm
            is collision free at them and (``sampler.collision.check_path``) on the straight joint
            path to them from ``current``, scored by ``gains`` and normalised per category (each
            category's best has ``gain`` 1), cut to the ``sampler.top_k`` best. Every returned
            viewpoint has ``joints`` and a finite ``gain`` >= 0. Computed on the first call and
            the same list afterwards; a planner that makes its own candidates need not call it.
        voxels: ``voxels(viewpoints) -> list[np.ndarray]``: per viewpoint, the sorted unique
            int64 ids of the unknown voxels of ``occupancy`` its camera sees (rays over a coarse
            image grid, up to 1 m, stopping at the first occupied voxel); equal ids mean the same
            voxel, so overlapping views can be compared. Computed per call.
        edge_ok: ``edge_ok(a, b)``: whether the arm may move from configuration ``a`` to ``b``
            along the straight joint-space path: no checked point of the arm (camera, flange,
            wrist, forearm, elbow) touches an obstacle of ``occupancy`` on the path or at ``b``,
            and the arm does not collide with itself (``sampler.collision``; with
            ``check_path`` off only ``b`` is checked; ``a`` is never checked: the arm is
            there). ``a`` and ``b`` are :class:`Viewpoint` objects with ``joints`` or joint
            arrays [6] or [E, 6] (broadcast against each other); returns a ``bool`` for two
            single configurations and an [E] bool array otherwise. The planning step checks
            every plan with it from ``current`` through the returned viewpoints and cuts a plan
            at its first rejected motion, so a plan that ignores it loses its tail.
    """

    occupancy: OccupancyMap
    current: Viewpoint
    T_world_base: np.ndarray
    targets: Sequence[Target]
    arm: Any
    table: Any
    gains: Mapping[str, GainMetric]
    sampler: Any
    intrinsics: CameraIntrinsics | None
    candidates: Callable[[], list[Viewpoint]]
    voxels: Callable[[Sequence[Viewpoint]], list[np.ndarray]]
    edge_ok: EdgeCheck


__all__ = ["EdgeCheck", "JointsLike", "PlanningContext"]
