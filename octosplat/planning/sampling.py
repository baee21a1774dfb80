"""Candidate viewpoints: spheres around fruit targets and frontier centroids, row-prior planes.

Also the pipeline's ``sampler:`` section (:class:`SamplerConfig`), which groups everything from
targets to the top-K cut. Sampling is pure geometry in the world frame: reachability, collision
and gains come later (:mod:`octosplat.planning.candidates`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from octosplat.core.interfaces import PluginConfig
from octosplat.core.types import Target, Viewpoint
from octosplat.planning.filtering import CollisionConfig
from octosplat.planning.targets import TargetConfig

log = logging.getLogger(__name__)


class SamplerConfig(PluginConfig):
    """Viewpoint sampling, filtering and selection (the ``sampler:`` section); Table II defaults.

    Row prior: the base drives along the row in the aisle's middle, so in the mobile-base frame
    of a waypoint (x along the row, y left, z up, ``robot.base_height`` above the ground) the
    row's centre line runs parallel to x at ``row_spacing / 2`` to the ``row_side``.
    """

    radius: float = Field(0.4, gt=0, description="Radius r of the viewpoint sphere around a target, metres.")
    azimuths: int = Field(
        10, ge=1, description="N_phi: distinct azimuths on the sphere (evenly over 360 deg)."
    )
    elevations: int = Field(
        5, ge=1, description="N_theta: elevations on the sphere, evenly over elevation_range_deg."
    )
    elevation_range_deg: tuple[float, float] = Field(
        (-60.0, 60.0),
        description="Lowest and highest elevation of the sphere samples, degrees above horizontal.",
    )
    azimuth_offset_deg: float = Field(
        0.0, description="Azimuth of the first sphere sample, degrees from world x."
    )
    frontier_radius: float | None = Field(
        None, gt=0, description="Sphere radius around frontier centroids, metres (null: radius)."
    )
    max_frontiers: int = Field(
        10,
        ge=0,
        description="Frontier centroids sampled around, the nearest to the arm within its reach first.",
    )
    bootstrap: bool = Field(True, description="Add the row-prior (bootstrap) exploration viewpoints.")
    row_spacing: float = Field(
        1.5,
        gt=0,
        description="Distance between crop-row centre lines, metres; the mapped row's centre line is half "
        "of it from the base (the simulated scenes' waypoints: 0.75 m).",
    )
    plant_height: float = Field(0.9, gt=0, description="Average plant height above the ground, metres.")
    row_side: Literal["left", "right"] = Field(
        "left", description="Side of the base (its +y is left) the mapped row is on."
    )
    bootstrap_distance: float = Field(
        0.45, gt=0, description="Distance of the bootstrap plane from the row's centre plane, metres."
    )
    bootstrap_span: float = Field(
        0.8, ge=0, description="Length of the bootstrap grid along the row, metres."
    )
    bootstrap_columns: int = Field(5, ge=1, description="Bootstrap viewpoints along the row.")
    bootstrap_rows: int = Field(4, ge=1, description="Bootstrap viewpoints over the height.")
    bootstrap_min_height: float = Field(
        0.25,
        ge=0,
        description="Lowest bootstrap viewpoint above the ground, metres (the highest: plant_height).",
    )
    merge_distance: float = Field(
        0.03,
        ge=0,
        description="Reachable viewpoints of one category this close (m) and within merge_angle_deg are "
        "merged into one (the closest to its wish).",
    )
    merge_angle_deg: float = Field(
        10.0,
        ge=0,
        le=180,
        description="Largest angle between the optical axes of merged viewpoints, degrees.",
    )
    top_k: int = Field(20, ge=1, description="K: best-scoring viewpoints kept for the planning graph.")
    targets: TargetConfig = Field(default_factory=TargetConfig, description="Fruit target clustering.")
    collision: CollisionConfig = Field(default_factory=CollisionConfig, description="Collision filtering.")

    @model_validator(mode="after")
    def _ranges(self) -> SamplerConfig:
        lo, hi = self.elevation_range_deg
        if not -90.0 <= lo <= hi <= 90.0:
            raise ValueError(f"elevation_range_deg must satisfy -90 <= low <= high <= 90, got {[lo, hi]}")
        if self.bootstrap_min_height > self.plant_height:
            raise ValueError(
                f"bootstrap_min_height {self.bootstrap_min_height} exceeds plant_height {self.plant_height}"
            )
        return self


@dataclass(frozen=True)
class Workspace:
    """A ball containing every reachable camera centre: the arm's shoulder and its reach.

    Attributes:
        center: [3] shoulder (joint 2 axis point) in world coordinates, metres.
        radius: largest reachable camera distance from it, metres.
    """

    center: np.ndarray
    radius: float

    def distance_outside(self, points: np.ndarray) -> np.ndarray:
        """[N] metres by which ``points`` [N, 3] lie beyond the ball (<= 0 inside)."""
        return np.linalg.norm(np.asarray(points).reshape(-1, 3) - self.center, axis=1) - self.radius


def sphere_directions(config: SamplerConfig) -> np.ndarray:
    """[N_theta * N_phi, 3] unit vectors from a target to its viewpoints (elevation-major).

    Azimuths are ``offset + 360 k / N_phi`` for ``k < N_phi`` (0 and 360 degrees are the same
    azimuth, so it is sampled once); elevations run evenly over ``elevation_range_deg``.
    """
    az = np.deg2rad(config.azimuth_offset_deg + 360.0 * np.arange(config.azimuths) / config.azimuths)
    lo, hi = config.elevation_range_deg
    el = np.deg2rad(np.linspace(lo, hi, config.elevations) if config.elevations > 1 else [0.5 * (lo + hi)])
    E, A = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)


def look_at_many(eyes: np.ndarray, targets: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """[N, 4, 4] camera poses at ``eyes`` [N, 3] looking at ``targets`` [N, 3]: the vectorised
    :func:`octosplat.core.geometry.look_at` (OpenCV axes, image up towards ``up``, default +z)."""
    eyes = np.asarray(eyes, dtype=np.float64).reshape(-1, 3)
    z = np.asarray(targets, dtype=np.float64).reshape(-1, 3) - eyes
    norm = np.linalg.norm(z, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("look_at_many: an eye coincides with its target")
    z /= norm
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    # looking along up: any perpendicular axis, as look_at picks it
    for fallback in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        bad = np.linalg.norm(x, axis=1) < 1e-6
        x[bad] = np.cross(z[bad], fallback)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    T = np.tile(np.eye(4), (len(eyes), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, np.cross(z, x), z, eyes
    return T


def sphere_viewpoints(
    center: np.ndarray, radius: float, config: SamplerConfig, kind: str, target_id: int | None
) -> list[Viewpoint]:
    """Viewpoints on a sphere of ``radius`` (m) about ``center`` [3], each looking at it with the
    image upright (camera -y towards world +z as far as the view allows)."""
    center = np.asarray(center, dtype=np.float64)
    eyes = center + radius * sphere_directions(config)
    poses = look_at_many(eyes, np.broadcast_to(center, eyes.shape))
    return [Viewpoint(T, kind=kind, target_id=target_id) for T in poses]


def exploitation_viewpoints(
    targets: list[Target], config: SamplerConfig, workspace: Workspace | None = None
) -> list[Viewpoint]:
    """Sphere viewpoints around fruit targets (``target_id`` = index in ``targets``).

    A target whose whole sphere lies outside ``workspace`` gets no viewpoints; the reason is
    logged (reachability drops what else cannot be reached).
    """
    out: list[Viewpoint] = []
    for i, t in enumerate(targets):
        if workspace is not None:
            gap = float(workspace.distance_outside(t.centroid)[0]) - config.radius
            if gap > 0:
                log.info(
                    "target %d at %s is %.2f m outside the arm's workspace: no candidates",
                    i,
                    np.round(t.centroid, 3),
                    gap,
                )
                continue
        out.extend(sphere_viewpoints(t.centroid, config.radius, config, "exploitation", i))
    return out


def frontier_targets(
    frontiers: np.ndarray, config: SamplerConfig, workspace: Workspace | None = None
) -> list[Target]:
    """The frontier centroids [M, 3] worth sampling: finite, with part of their sphere inside the
    workspace, at most ``max_frontiers`` of them, nearest to the arm first."""
    f = np.asarray(frontiers, dtype=np.float64).reshape(-1, 3)
    f = f[np.all(np.isfinite(f), axis=1)]
    if workspace is not None and len(f):
        radius = config.frontier_radius or config.radius
        gap = workspace.distance_outside(f) - radius
        order = np.argsort(gap, kind="stable")
        order = order[gap[order] <= 0]
        if len(order) < len(f):
            log.debug("frontiers: %d of %d centroids out of reach", len(f) - len(order), len(f))
        f = f[order]
    return [Target(centroid=c, kind="frontier") for c in f[: config.max_frontiers]]


def exploration_viewpoints(frontiers: list[Target], config: SamplerConfig) -> list[Viewpoint]:
    """Sphere viewpoints around frontier centroids (``target_id`` = index in ``frontiers``)."""
    radius = config.frontier_radius or config.radius
    out: list[Viewpoint] = []
    for i, t in enumerate(frontiers):
        out.extend(sphere_viewpoints(t.centroid, radius, config, "exploration", i))
    return out


def bootstrap_viewpoints(
    T_world_base: np.ndarray, config: SamplerConfig, base_height: float = 0.0
) -> list[Viewpoint]:
    """Row-prior viewpoints: a grid on the plane parallel to the row at ``bootstrap_distance``
    from its centre plane, from ``bootstrap_min_height`` to ``plant_height`` above the ground
    (``base_height`` metres below the base frame's origin), each looking perpendicularly at the
    row with the image upright."""
    side = 1.0 if config.row_side == "left" else -1.0
    half = 0.5 * config.bootstrap_span
    xs = np.linspace(-half, half, config.bootstrap_columns) if config.bootstrap_columns > 1 else np.zeros(1)
    if config.bootstrap_rows > 1:
        zs = np.linspace(config.bootstrap_min_height, config.plant_height, config.bootstrap_rows)
    else:
        zs = np.array([0.5 * (config.bootstrap_min_height + config.plant_height)])
    zs = zs - base_height
    y_row = side * 0.5 * config.row_spacing
    y_cam = y_row - side * config.bootstrap_distance
    T = np.asarray(T_world_base, dtype=np.float64)
    Z, X = np.meshgrid(zs, xs, indexing="ij")
    local = np.stack([X.ravel(), np.full(X.size, y_cam), Z.ravel()], axis=1)
    eyes = local @ T[:3, :3].T + T[:3, 3]
    ats = eyes + T[:3, :3] @ np.array([0.0, y_row - y_cam, 0.0])
    poses = look_at_many(eyes, ats, up=T[:3, 2])
    return [Viewpoint(P, kind="bootstrap", T_world_base=T.copy()) for P in poses]
