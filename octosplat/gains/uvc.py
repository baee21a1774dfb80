"""Unknown Voxel Count (``uvc``): how much unknown space a candidate would see, for exploration.

Per ray, the unknown voxels crossed before the first occupied voxel (or the range), summed over
the rays of a full field-of-view grid. With the default ``volume`` weighting the sum estimates the
number of distinct unknown voxels in view (Delmerico et al.'s unobserved-voxel count without its
entropy and visibility factors, as the OctoSplat reference code uses it); with ``ray`` weighting
it is the reference code's plain per-ray count.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.interfaces import UNKNOWN, OccupancyMap, PluginConfig
from octosplat.core.types import Target, Viewpoint
from octosplat.gains.base import RayGain, RayGainConfig, concat_grids
from octosplat.gains.rays import camera_rays, plane_grid, rays_per_side


class UVCConfig(RayGainConfig):
    """Config of :class:`UVC`: a full field-of-view ray grid, dense at ``max_range``."""

    type: Literal["uvc"] = "uvc"
    rays_per_voxel: float = Field(
        1.0, gt=0, description="Rays per voxel edge at max_range: spacing = resolution / this."
    )


class UVC(RayGain):
    """Unknown voxels before the first occupied one, summed over a field-of-view ray grid."""

    name: ClassVar[str] = "uvc"
    Config: ClassVar[type[PluginConfig]] = UVCConfig

    def score(
        self,
        occupancy: OccupancyMap,
        viewpoints: Sequence[Viewpoint],
        targets: Sequence[Target] | None = None,
    ) -> np.ndarray:
        """[N] float64 unknown voxel count of each viewpoint (targets are not used).

        Raises:
            ValidationError: naming ``viewpoints[i].T_world_cam`` for a non-rigid pose.
        """
        cfg = self.config
        poses = self.poses(viewpoints)
        if not poses:
            return np.zeros(0)
        fov = self.field_of_view()
        spacing = float(occupancy.resolution) / cfg.rays_per_voxel
        nx = rays_per_side(fov.x_max - fov.x_min, cfg.max_range, spacing, cfg.min_rays, cfg.max_rays)
        ny = rays_per_side(fov.y_max - fov.y_min, cfg.max_range, spacing, cfg.min_rays, cfg.max_rays)
        plane, area = plane_grid(fov.x_min, fov.x_max, fov.y_min, fov.y_max, nx, ny)
        parts = []
        for i, T in enumerate(poses):
            dirs, omega = camera_rays(T, plane, area)
            parts.append((i, T[:3, 3], dirs, omega, cfg.max_range))
        cast = self.cast(occupancy, concat_grids(parts), len(poses))
        unknown = np.asarray(cast.runs.state) == UNKNOWN
        return np.bincount(cast.view_of[unknown], weights=cast.weight[unknown], minlength=len(poses))
