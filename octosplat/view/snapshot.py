"""The map state the viewer shows, as plain arrays: :class:`MapSnapshot` and its layers.

:func:`map_layers` reads the live components of a run (through their interfaces only),
:func:`gaussians_from_ply` the standard 3DGS .ply every backbone exports. Nothing here draws.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.core.interfaces import OccupancyMap, SplatBackbone
from octosplat.core.types import CameraIntrinsics, SemanticClass, Viewpoint
from octosplat.view.scene import gaussian_covariances

VOXEL_CLASSES = tuple(int(c) for c in SemanticClass)
"""Classes whose occupied voxels the viewer shows (each likeliest-class set separately)."""


@dataclass
class GaussianLayer:
    """Gaussians ready to draw.

    Attributes:
        centers: [N, 3] float32 world positions, metres.
        covariances: [N, 3, 3] float32 world covariances, square metres.
        rgbs: [N, 3] float32 colour in [0, 1].
        opacities: [N, 1] float32 in (0, 1).
        labels: [N] int64 class per Gaussian (the backbone's class rule; -1 uncertain).
    """

    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.centers)


@dataclass
class FruitLayer:
    """Fruit clusters (phenotyping).

    Attributes:
        ids: [F] int64 fruit ids.
        centroids: [F, 3] float64 world positions, metres.
        volumes: [F] float64 convex-hull volumes, cubic metres.
        points: [P, 3] float64 the reconstructed fruit points they were clustered from.
    """

    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    centroids: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    volumes: np.ndarray = field(default_factory=lambda: np.zeros(0))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass
class MapSnapshot:
    """Everything the viewer draws after one viewpoint (world frame, metres).

    Attributes:
        gaussians: the splat map, or None without a backbone (or one with no .ply export).
        voxel_points: [V, 3] centres of occupied voxels.
        voxel_labels: [V] int64 likeliest class of each.
        voxel_size: edge of a voxel, metres.
        frontiers: [M, 3] frontier centroids.
        camera_path: [K, 3] positions of the cameras mapped so far, in order.
        camera_poses: [J, 4, 4] camera poses (OpenCV axes to world) to draw frustums at.
        candidates: [C, 4, 4] poses of the scored candidate views of the last plan.
        candidate_gains: [C] their gains (normalised per kind).
        candidate_kinds: [C] ``exploration`` / ``exploitation`` / ``bootstrap``.
        plan: [P, 4, 4] the chosen viewpoints, in execution order (the path to come).
        fruits: fruit clusters and their volumes.
        fov_y: vertical field of view of the camera, radians.
        aspect: image width over height.
        viewpoints: viewpoints mapped.
        caption: one line of status text (run, viewpoint, counts).
    """

    gaussians: GaussianLayer | None = None
    voxel_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    voxel_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    voxel_size: float = 0.05
    frontiers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    camera_path: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    camera_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    candidate_gains: np.ndarray = field(default_factory=lambda: np.zeros(0))
    candidate_kinds: list[str] = field(default_factory=list)
    plan: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    fruits: FruitLayer = field(default_factory=FruitLayer)
    fov_y: float = math.radians(60.0)
    aspect: float = 4.0 / 3.0
    viewpoints: int = 0
    caption: str = ""


def camera_shape(intrinsics: CameraIntrinsics | None) -> tuple[float, float]:
    """(vertical field of view in radians, width / height) of a pinhole camera (60 deg, 4:3
    without one)."""
    if intrinsics is None:
        return math.radians(60.0), 4.0 / 3.0
    return 2.0 * math.atan(0.5 * intrinsics.height / intrinsics.fy), intrinsics.width / intrinsics.height


def poses(viewpoints: list[Viewpoint]) -> np.ndarray:
    """[K, 4, 4] camera poses of ``viewpoints``."""
    if not viewpoints:
        return np.zeros((0, 4, 4))
    return np.stack([np.asarray(v.T_world_cam, dtype=np.float64) for v in viewpoints])


def to_numpy(x: Any) -> np.ndarray:
    """A torch tensor (any device) or array-like as a numpy array."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def gaussians_from_ply(ply: Any, labels: np.ndarray | None = None) -> GaussianLayer:
    """Drawable Gaussians from a :class:`~octosplat.splat.export.GaussianPly`.

    Args:
        ply: the Gaussians as read from a 3DGS .ply.
        labels: [N] class per Gaussian; None (or a count that does not match) marks all of them
            uncertain.
    """
    n = len(ply.means)
    lab = None if labels is None else np.asarray(labels, dtype=np.int64).reshape(-1)
    if lab is None or len(lab) != n:
        lab = np.full(n, -1, dtype=np.int64)
    return GaussianLayer(
        centers=np.asarray(ply.means, dtype=np.float32),
        covariances=gaussian_covariances(ply.log_scales, ply.quats),
        rgbs=np.clip(ply.colors, 0.0, 1.0).astype(np.float32),
        opacities=np.asarray(ply.opacities, dtype=np.float32).reshape(-1, 1),
        labels=lab,
    )


def backbone_gaussians(backbone: SplatBackbone) -> GaussianLayer | None:
    """The backbone's Gaussians through its .ply export, with its class labels; None when it has
    no Gaussians or no .ply export."""
    from octosplat.splat.export import read_gaussian_ply

    if backbone.num_gaussians == 0:
        return None
    with tempfile.TemporaryDirectory(prefix="octosplat-view-") as tmp:
        written = backbone.export_ply(Path(tmp) / "gaussians.ply")
        if written is None:
            return None
        ply = read_gaussian_ply(written)
    return gaussians_from_ply(ply, to_numpy(backbone.class_labels()))


def voxel_layer(occupancy: OccupancyMap) -> tuple[np.ndarray, np.ndarray]:
    """([V, 3] occupied voxel centres, [V] int64 likeliest class) over :data:`VOXEL_CLASSES`."""
    pts, labs = [], []
    for cls in VOXEL_CLASSES:
        p = np.asarray(occupancy.occupied_points(label=cls), dtype=np.float64).reshape(-1, 3)
        pts.append(p)
        labs.append(np.full(len(p), cls, dtype=np.int64))
    return np.concatenate(pts), np.concatenate(labs)


def map_layers(occupancy: OccupancyMap, backbone: SplatBackbone | None) -> dict[str, Any]:
    """The map part of a :class:`MapSnapshot` (``gaussians``, ``voxel_*``, ``frontiers``) as
    keyword arguments, read through the two maps' interfaces."""
    points, labels = voxel_layer(occupancy)
    return {
        "gaussians": None if backbone is None else backbone_gaussians(backbone),
        "voxel_points": points,
        "voxel_labels": labels,
        "voxel_size": float(occupancy.resolution),
        "frontiers": np.asarray(occupancy.frontiers(), dtype=np.float64).reshape(-1, 3),
    }


def fruit_layer(result: Any, points: np.ndarray) -> FruitLayer:
    """A :class:`FruitLayer` from a :class:`~octosplat.eval.phenotyping.PhenotypingResult`."""
    fruits = list(result.fruits)
    return FruitLayer(
        ids=np.array([f.id for f in fruits], dtype=np.int64),
        centroids=np.array([f.centroid for f in fruits], dtype=np.float64).reshape(-1, 3),
        volumes=np.array([f.volume for f in fruits], dtype=np.float64),
        points=np.asarray(points, dtype=np.float64).reshape(-1, 3),
    )
