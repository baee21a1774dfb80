"""Simulated RGB-D scans for occupancy tests: Open3D ray casting on boxes, spheres and plant-like clutter.

Depth is exact z-depth along the optical axis for pixel centres (OpenCV axes), labels come from the
geometry hit (background, fruit, leaf); pixels that hit nothing have depth 0.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass


class MeshScene:
    """Triangle meshes with a semantic class each, rendered by Open3D's RaycastingScene."""

    def __init__(self) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        self.classes: dict[int, int] = {}

    def add(self, mesh: o3d.geometry.TriangleMesh, label: int) -> None:
        """Add a legacy triangle mesh with semantic class ``label``."""
        gid = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self.classes[int(gid)] = int(label)

    def add_box(self, lo, hi, label: int) -> None:
        """Axis-aligned box from corner ``lo`` to ``hi`` (metres)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        m = o3d.geometry.TriangleMesh.create_box(*(hi - lo))
        m.translate(lo)
        self.add(m, label)

    def add_sphere(self, centre, radius: float, label: int) -> None:
        """Sphere at ``centre`` (metres)."""
        m = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=24)
        m.translate(np.asarray(centre, float))
        self.add(m, label)

    def render(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray, frame_id: int = 0) -> Frame:
        """The frame a camera at ``T_world_cam`` sees (depth 0 where no geometry is hit)."""
        k = intrinsics
        u, v = np.meshgrid(np.arange(k.width) + 0.5, np.arange(k.height) + 0.5)
        d_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
        d_world = d_cam @ T_world_cam[:3, :3].T
        o = np.broadcast_to(T_world_cam[:3, 3], d_world.shape)
        rays = np.concatenate([o, d_world], axis=-1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        depth = np.where(hit, t, 0.0).astype(np.float32)
        lut = np.zeros(max(self.classes) + 2, dtype=np.int64)
        for g, c in self.classes.items():
            lut[g] = c
        labels = np.where(hit, lut[np.where(hit, gid, 0)], int(SemanticClass.BACKGROUND))
        rgb = np.zeros((k.height, k.width, 3), dtype=np.uint8)
        return Frame(
            rgb,
            depth,
            k,
            T_world_cam,
            labels=labels,
            confidence=np.ones_like(depth, dtype=np.float32),
            frame_id=frame_id,
        )


def plant_row(seed: int = 0) -> MeshScene:
    """A short crop row: ground, a back wall, stems, leaves and fruits around x in [0, 1] m."""
    rng = np.random.default_rng(seed)
    s = MeshScene()
    B, F, L = int(SemanticClass.BACKGROUND), int(SemanticClass.FRUIT), int(SemanticClass.LEAF)
    s.add_box([-1.0, -0.5, -0.05], [2.0, 1.5, 0.0], B)  # ground
    s.add_box([-1.0, 1.2, 0.0], [2.0, 1.25, 1.5], B)  # back wall
    for x in (0.1, 0.5, 0.9):
        s.add_box([x - 0.01, 0.5, 0.0], [x + 0.01, 0.52, 1.0], L)  # stem
        for _ in range(6):
            c = np.array([x, 0.5, 0.0]) + rng.uniform([-0.15, -0.12, 0.2], [0.15, 0.12, 0.95])
            size = rng.uniform([0.05, 0.05, 0.004], [0.12, 0.10, 0.01])
            m = o3d.geometry.TriangleMesh.create_box(*size)
            m.translate(-size / 2)
            R = o3d.geometry.get_rotation_matrix_from_xyz(rng.uniform(-0.8, 0.8, 3))
            m.rotate(R, center=np.zeros(3))
            m.translate(c)
            s.add(m, L)
        for _ in range(3):
            c = np.array([x, 0.5, 0.0]) + rng.uniform([-0.12, -0.1, 0.25], [0.12, 0.1, 0.9])
            s.add_sphere(c, rng.uniform(0.025, 0.04), F)
    return s


def row_poses(n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` camera poses 0.5 to 0.7 m in front of the row (y < 0.5), looking at it."""
    rng = np.random.default_rng(seed)
    poses = []
    for i in range(n):
        x = -0.1 + 1.2 * (i + 0.5) / n
        eye = np.array([x, rng.uniform(-0.2, 0.0), rng.uniform(0.35, 0.8)])
        target = np.array([x + rng.uniform(-0.2, 0.2), 0.5, rng.uniform(0.3, 0.8)])
        poses.append(look_at(eye, target))
    return poses


def pinhole(width: int = 32, height: int = 24, hfov_deg: float = 60.0) -> CameraIntrinsics:
    """A small square-pixel camera with the principal point at the centre."""
    return CameraIntrinsics.from_fov(width, height, hfov_deg)


def depth_frame(
    depth: np.ndarray,
    T_world_cam: np.ndarray,
    labels: np.ndarray | None = None,
    hfov_deg: float = 60.0,
) -> Frame:
    """A frame from a depth image (metres) with optional labels (confidence 1)."""
    H, W = depth.shape
    k = pinhole(W, H, hfov_deg)
    conf = None if labels is None else np.ones((H, W), np.float32)
    return Frame(
        np.zeros((H, W, 3), np.uint8),
        depth.astype(np.float32),
        k,
        T_world_cam,
        labels=labels,
        confidence=conf,
    )


def greenhouse_frames(n: int = 6, width: int = 160, height: int = 120, seed: int = 0) -> list[Frame]:
    """Frames of the simulator's greenhouse row 1 along x, labelled with the ground truth.

    Camera positions carry small offsets so that none lies exactly on a voxel corner.
    """
    from octosplat.sim.scenes import GreenhouseScene, default_intrinsics

    scene = GreenhouseScene.create(row=1, seed=seed)
    K = default_intrinsics(width, height)
    frames = []
    for i, x in enumerate(np.linspace(0.2, 1.2, n)):
        T = look_at([x + 0.0123, -0.5537, 0.4117 + 0.1 * (i % 3)], [x + 0.1, 0.0, 0.45])
        f = scene.observe(K, T)
        frames.append(f.with_segmentation(f.ground_truth.labels, np.ones(f.depth.shape, np.float32)))
    return frames
