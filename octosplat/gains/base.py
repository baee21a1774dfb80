"""What the ray-based gains share: camera and ray-density options, viewpoint checks, batched casting.

Every candidate's rays go through the map in one ``OccupancyMap.cast`` call; subclasses turn the
returned runs into a score per candidate. Works with any occupancy map that implements ``cast``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import GainMetric, OccupancyMap, PluginConfig, RayRuns
from octosplat.core.types import Target, Viewpoint, check_rigid
from octosplat.gains.rays import DEFAULT_HFOV_DEG, FieldOfView, RayGrid, crossing_weights


class RayGainConfig(PluginConfig):
    """Options of every ray-based gain (subclasses add ``type`` and their own fields)."""

    max_range: float = Field(1.0, gt=0, description="Rays end at the first occupied voxel or here, metres.")
    hfov_deg: float | None = Field(
        None,
        gt=0,
        lt=180,
        description="Horizontal field of view, degrees (null: the pipeline's camera, else 60).",
    )
    vfov_deg: float | None = Field(
        None,
        gt=0,
        lt=180,
        description="Vertical field of view, degrees (null: the pipeline's camera, else 4:3).",
    )
    rays_per_voxel: float = Field(
        1.5, gt=0, description="Rays per voxel edge at the reference depth: spacing = resolution / this."
    )
    min_rays: int = Field(8, ge=1, description="Fewest rays along each image axis.")
    max_rays: int = Field(32, ge=1, description="Most rays along each image axis.")
    weighting: Literal["volume", "ray"] = Field(
        "volume",
        description="volume: each crossing counts the voxels its ray's solid angle covers there, so scores "
        "estimate voxel counts; ray: each crossing counts 1 (the reference code's per-ray sums).",
    )

    @model_validator(mode="after")
    def _ray_bounds(self) -> RayGainConfig:
        if self.min_rays > self.max_rays:
            raise ValueError(f"min_rays ({self.min_rays}) exceeds max_rays ({self.max_rays})")
        return self


@dataclass
class CastViews:
    """The runs of all candidates' rays with per-crossing bookkeeping.

    Attributes:
        grid: the rays cast.
        runs: what the map returned.
        ray_of: [V] ray index of each crossing.
        view_of: [V] candidate index of each crossing.
        weight: [V] what each crossing counts for (see ``weighting``).
    """

    grid: RayGrid
    runs: RayRuns
    ray_of: np.ndarray
    view_of: np.ndarray
    weight: np.ndarray


class RayGain(GainMetric):
    """Base of gains computed from rays cast from each candidate camera."""

    def field_of_view(self) -> FieldOfView:
        """The camera's normalised-plane extent: the config's angles, else the pipeline camera's."""
        cfg = self.config
        k = self.context.intrinsics
        if cfg.hfov_deg is None and cfg.vfov_deg is None and k is not None:
            return FieldOfView.from_intrinsics(k)
        h = cfg.hfov_deg
        if h is None:
            h = float(np.rad2deg(2 * np.arctan(k.width / (2 * k.fx)))) if k is not None else DEFAULT_HFOV_DEG
        v = cfg.vfov_deg
        if v is None:
            v = float(np.rad2deg(2 * np.arctan(np.tan(np.deg2rad(h) / 2) * 3 / 4)))
        return FieldOfView.from_degrees(h, v)

    @staticmethod
    def poses(viewpoints: Sequence[Viewpoint]) -> list[np.ndarray]:
        """Each candidate's ``T_world_cam``, checked rigid (errors name ``viewpoints[i]``)."""
        return [
            check_rigid(vp.T_world_cam, f"viewpoints[{i}].T_world_cam") for i, vp in enumerate(viewpoints)
        ]

    @staticmethod
    def target_of(viewpoints: Sequence[Viewpoint], targets: Sequence[Target] | None, i: int) -> Target:
        """``targets[viewpoints[i].target_id]``, or a ValidationError naming the field."""
        tid = viewpoints[i].target_id
        if targets is None or tid is None or not 0 <= int(tid) < len(targets):
            n = 0 if targets is None else len(targets)
            raise ValidationError(f"viewpoints[{i}].target_id", tid, f"an index into the {n} targets")
        return targets[int(tid)]

    def cast(self, occupancy: OccupancyMap, grid: RayGrid, n_views: int) -> CastViews:
        """Cast every ray of ``grid`` once and attach ray, view and weight to each crossing."""
        runs = occupancy.cast(grid.origins, grid.directions, grid.ranges)
        lengths = np.diff(runs.offsets)
        ray_of = np.repeat(np.arange(len(lengths)), lengths)
        if self.config.weighting == "volume":
            weight = crossing_weights(runs.centers, ray_of, grid, float(occupancy.resolution))
        else:
            weight = np.ones(len(ray_of))
        return CastViews(grid, runs, ray_of, grid.view[ray_of], weight)


def concat_grids(parts: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, float]]) -> RayGrid:
    """Join per-view (view index, origin [3], directions [n, 3], solid angles [n], range) into one grid."""
    if not parts:
        z = np.zeros((0, 3))
        return RayGrid(z, z, np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
    counts = [len(p[2]) for p in parts]
    return RayGrid(
        origins=np.concatenate([np.repeat(p[1][None], n, axis=0) for p, n in zip(parts, counts)]),
        directions=np.concatenate([p[2] for p in parts]),
        solid_angle=np.concatenate([p[3] for p in parts]),
        ranges=np.concatenate([np.full(n, p[4]) for p, n in zip(parts, counts)]),
        view=np.repeat(np.array([p[0] for p in parts], dtype=np.int64), counts),
    )
