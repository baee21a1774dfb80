"""OSAMCEP (``osamcep``): occlusion- and semantic-aware multi-class entropy with proximity, for exploitation.

For a candidate looking at a fruit target, rays are cast over the projection of the target's box
grown by ``d_max``. Along each ray, every voxel within ``d_max`` of the target's box that is
unknown or most likely of the target class (occupied, likeliest class fruit) adds
``P_vis * H``: ``H`` is the entropy (nats) of its categorical distribution over free and the
classes, ``P_vis`` the probability that every voxel before it on the ray is empty (Cuaran et al.,
following Delmerico et al.'s visibility). Summed over rays (``volume`` weighting: per voxel in
view), so views that would show many uncertain target voxels unoccluded score high.

Choices against the reference code (research notes 4.2 to 4.4): visibility is exclusive of the
voxel itself (Delmerico's definition; one of the reference's two versions); voxels the map calls
free are transparent (the reference drops probably-free runs from its rays); proximity is
measured to the target's box, which for a point target is the reference's sphere of ``d_max``; the
ray grid follows the map resolution instead of a pixel stride that left 4 rays per view at 0.05 m.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.interfaces import FREE, OCCUPIED, UNKNOWN, OccupancyMap, PluginConfig
from octosplat.core.types import NUM_CLASSES, SemanticClass, Target, Viewpoint
from octosplat.gains.base import RayGain, RayGainConfig, concat_grids
from octosplat.gains.rays import box_on_plane, camera_rays, plane_grid, rays_per_side
from octosplat.occupancy.sensor_model import entropy


class OSAMCEPConfig(RayGainConfig):
    """Config of :class:`OSAMCEP`."""

    type: Literal["osamcep"] = "osamcep"
    rays_per_voxel: float = Field(
        3.0, gt=0, description="Rays per voxel edge at the target's distance: spacing = resolution / this."
    )
    d_max: float = Field(0.10, gt=0, description="Voxels within this distance (m) of the target's box count.")
    target_class: int = Field(
        int(SemanticClass.FRUIT), ge=0, lt=NUM_CLASSES, description="Class whose likely voxels count (fruit)."
    )
    free_transparent: bool = Field(
        True, description="Voxels the map calls free do not lower the visibility of those behind them."
    )


class OSAMCEP(RayGain):
    """Visibility-weighted multi-class entropy of unknown and likely-fruit voxels near each target."""

    name: ClassVar[str] = "osamcep"
    Config: ClassVar[type[PluginConfig]] = OSAMCEPConfig

    def score(
        self,
        occupancy: OccupancyMap,
        viewpoints: Sequence[Viewpoint],
        targets: Sequence[Target] | None = None,
    ) -> np.ndarray:
        """[N] float64 gain of each viewpoint about ``targets[viewpoint.target_id]``.

        Raises:
            ValidationError: naming ``viewpoints[i].target_id`` when it does not index ``targets``,
                or ``viewpoints[i].T_world_cam`` for a non-rigid pose.
        """
        cfg = self.config
        poses = self.poses(viewpoints)
        if not poses:
            return np.zeros(0)
        boxes = [self._box(self.target_of(viewpoints, targets, i)) for i in range(len(poses))]
        fov = self.field_of_view()
        spacing = float(occupancy.resolution) / cfg.rays_per_voxel
        parts = []
        for i, (T, (lo, hi)) in enumerate(zip(poses, boxes)):
            rect = box_on_plane(T, lo - cfg.d_max, hi + cfg.d_max, fov)
            if rect is None:
                continue
            x0, x1, y0, y1 = rect
            depth = float(np.linalg.norm(0.5 * (lo + hi) - T[:3, 3]))
            nx = rays_per_side(x1 - x0, depth, spacing, cfg.min_rays, cfg.max_rays)
            ny = rays_per_side(y1 - y0, depth, spacing, cfg.min_rays, cfg.max_rays)
            plane, area = plane_grid(x0, x1, y0, y1, nx, ny)
            dirs, omega = camera_rays(T, plane, area)
            far = np.linalg.norm(np.array([lo, hi]) - T[:3, 3], axis=1).max() + cfg.d_max
            parts.append((i, T[:3, 3], dirs, omega, min(cfg.max_range, float(far))))
        if not parts:
            return np.zeros(len(poses))
        cast = self.cast(occupancy, concat_grids(parts), len(poses))
        runs = cast.runs
        state = np.asarray(runs.state)
        probs = np.asarray(runs.class_probs)
        # visibility: product of (1 - p_occ) over the voxels before each one on its ray
        p = np.where(state == FREE, 0.0, np.asarray(runs.p_occ)) if cfg.free_transparent else runs.p_occ
        log_clear = np.log1p(-np.clip(p, 0.0, 1.0 - 1e-12))
        inclusive = np.cumsum(log_clear)
        exclusive = inclusive - log_clear
        starts = np.asarray(runs.offsets[:-1])
        nonempty = np.diff(runs.offsets) > 0
        base = np.zeros(runs.num_rays)
        base[nonempty] = exclusive[starts[nonempty]]
        p_vis = np.exp(exclusive - base[cast.ray_of])
        # proximity to the candidate's target box and the semantic test
        lo = np.array([b[0] for b in boxes])[cast.view_of]
        hi = np.array([b[1] for b in boxes])[cast.view_of]
        gap = np.maximum(np.maximum(lo - runs.centers, 0.0), runs.centers - hi)
        near = (gap * gap).sum(axis=1) <= cfg.d_max**2
        likely_target = (state == OCCUPIED) & (np.argmax(probs[:, 1:], axis=1) == cfg.target_class)
        counted = near & ((state == UNKNOWN) | likely_target)
        terms = np.where(counted, p_vis * entropy(probs) * cast.weight, 0.0)
        return np.bincount(cast.view_of, weights=terms, minlength=len(poses))

    @staticmethod
    def _box(target: Target) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(target.centroid, dtype=np.float64).reshape(3)
        half = 0.5 * np.abs(np.asarray(target.extent, dtype=np.float64).reshape(3))
        return c - half, c + half
