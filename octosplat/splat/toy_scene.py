"""An analytic toy crop scene rendered to posed RGB-D-semantic frames, for backbone tests, the
conformance kit and benchmarks that must not depend on the simulator.

Ground plane, a far wall beyond the mapping range, stems (background, as in the paper's
classes), fruit spheres and tilted leaf discs, ray cast
exactly in numpy (no meshes). World frame: z up, metres; the "row" faces the cameras along +y.
Optional noise: Gaussian depth noise growing with depth squared, and object-level label flips
with confidence P when right and (1 - P) / 2 when wrong (the paper's segmentation noise model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth, SemanticClass

_FRUIT_RGB = np.array([0.80, 0.12, 0.10])
_LEAF_RGB = np.array([0.18, 0.55, 0.16])
_GROUND_RGB = np.array([0.45, 0.33, 0.22])
_WALL_RGB = np.array([0.55, 0.60, 0.65])
_STEM_RGB = np.array([0.50, 0.42, 0.30])
_LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


@dataclass(frozen=True)
class ToyScene:
    """Primitives of the toy scene.

    Attributes:
        fruit_centers: [F, 3] sphere centres, metres.
        fruit_radii: [F] sphere radii, metres.
        leaf_centers: [L, 3] disc centres.
        leaf_normals: [L, 3] unit disc normals.
        leaf_radii: [L] disc radii.
        stems: [K, 3] vertical stems (x, y, radius) from the ground to 0.8 m (background).
        wall_y: the far wall is the plane y = wall_y (background beyond the mapping range).
    """

    fruit_centers: np.ndarray
    fruit_radii: np.ndarray
    leaf_centers: np.ndarray
    leaf_normals: np.ndarray
    leaf_radii: np.ndarray
    stems: np.ndarray
    wall_y: float = 1.6

    @classmethod
    def make(cls, seed: int = 0, num_fruits: int = 5, num_leaves: int = 8) -> ToyScene:
        """A plant-like cluster around (0, 0, 0.5): fruits 3.5-5 cm, leaves 5-8 cm."""
        rng = np.random.default_rng(seed)
        fruit = np.column_stack(
            [
                rng.uniform(-0.15, 0.15, num_fruits),
                rng.uniform(-0.05, 0.05, num_fruits),
                rng.uniform(0.35, 0.65, num_fruits),
            ]
        )
        leaf = np.column_stack(
            [
                rng.uniform(-0.2, 0.2, num_leaves),
                rng.uniform(-0.08, 0.1, num_leaves),
                rng.uniform(0.3, 0.75, num_leaves),
            ]
        )
        normals = rng.normal(size=(num_leaves, 3)) * [0.6, 1.0, 0.6] + [0.0, -1.0, 0.3]
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        stems = np.array([[-0.05, 0.04, 0.012], [0.12, 0.02, 0.01], [-0.22, 0.06, 0.015]])
        return cls(
            fruit,
            rng.uniform(0.035, 0.05, num_fruits),
            leaf,
            normals,
            rng.uniform(0.05, 0.08, num_leaves),
            stems,
        )

    def cast(
        self, origins: np.ndarray, dirs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ray cast unit ``dirs`` [P, 3] from ``origins`` [P, 3].

        Returns:
            t [P] hit distance (inf for none), class [P] int64, instance [P] int64 (-1 none),
            colour [P, 3] float in [0, 1].
        """
        p = len(dirs)
        best = np.full(p, np.inf)
        cls_ = np.zeros(p, np.int64)
        inst = np.full(p, -1, np.int64)
        normal = np.zeros((p, 3))
        base = np.zeros((p, 3))
        hit_pt = np.zeros((p, 3))

        def take(t: np.ndarray, label: int, instance: int, n: np.ndarray, rgb: np.ndarray) -> None:
            closer = (t > 1e-6) & (t < best)
            best[closer] = t[closer]
            cls_[closer] = label
            inst[closer] = instance
            normal[closer] = n[closer] if n.ndim == 2 else n
            base[closer] = rgb

        with np.errstate(divide="ignore", invalid="ignore"):
            t = -origins[:, 2] / dirs[:, 2]
            take(
                np.where(t > 0, t, np.inf),
                int(SemanticClass.BACKGROUND),
                0,
                np.array([0, 0, 1.0]),
                _GROUND_RGB,
            )
            t = (self.wall_y - origins[:, 1]) / dirs[:, 1]
            take(
                np.where(t > 0, t, np.inf),
                int(SemanticClass.BACKGROUND),
                1,
                np.array([0, -1.0, 0]),
                _WALL_RGB,
            )
            for i, (c, r) in enumerate(zip(self.fruit_centers, self.fruit_radii)):
                oc = origins - c
                b = (oc * dirs).sum(1)
                disc = b * b - ((oc * oc).sum(1) - r * r)
                t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
                pts = origins + t[:, None] * dirs
                take(t, int(SemanticClass.FRUIT), 2 + i, (pts - c) / r, _FRUIT_RGB)
            for k, (x, y, r) in enumerate(self.stems):
                oc = origins[:, :2] - [x, y]
                a = (dirs[:, :2] ** 2).sum(1)
                b = (oc * dirs[:, :2]).sum(1)
                disc = b * b - a * ((oc * oc).sum(1) - r * r)
                t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
                z = origins[:, 2] + t * dirs[:, 2]
                t = np.where((disc >= 0) & (z >= 0.0) & (z <= 0.8), t, np.inf)
                pts = origins + t[:, None] * dirs
                n = np.column_stack([(pts[:, :2] - [x, y]) / r, np.zeros(len(pts))])
                take(t, int(SemanticClass.BACKGROUND), 50 + k, n, _STEM_RGB)
            for j, (c, n, r) in enumerate(zip(self.leaf_centers, self.leaf_normals, self.leaf_radii)):
                t = ((c - origins) @ n) / (dirs @ n)
                pts = origins + t[:, None] * dirs
                inside = np.linalg.norm(pts - c, axis=1) <= r
                facing = np.where((dirs @ n)[:, None] < 0, n, -n)
                take(np.where(inside, t, np.inf), int(SemanticClass.LEAF), 100 + j, facing, _LEAF_RGB)
        hit = np.isfinite(best)
        hit_pt[hit] = origins[hit] + best[hit, None] * dirs[hit]
        texture = 0.85 + 0.15 * np.sin(40.0 * hit_pt[:, 0]) * np.sin(
            40.0 * hit_pt[:, 2] + 33.0 * hit_pt[:, 1]
        )
        shade = 0.45 + 0.55 * np.clip(normal @ _LIGHT, 0.0, 1.0)
        color = np.clip(base * (shade * texture)[:, None], 0.0, 1.0)
        return best, cls_, np.where(hit, inst, -1), color


def toy_poses(
    n: int, radius: float = 0.55, center: tuple[float, float, float] = (0.0, 0.0, 0.5)
) -> list[np.ndarray]:
    """``n`` camera poses [4, 4] on an arc in front of the cluster, all looking at ``center``."""
    c = np.asarray(center)
    angles = np.linspace(-0.6, 0.6, n) if n > 1 else np.zeros(1)
    poses = []
    for k, a in enumerate(angles):
        eye = c + radius * np.array([np.sin(a), -np.cos(a), 0.0]) + [0.0, 0.0, 0.08 * np.cos(2.0 * k)]
        poses.append(look_at(eye, c))
    return poses


def render_toy_frame(
    scene: ToyScene,
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    frame_id: int = 0,
    depth_noise: float = 0.0,
    p_correct: float | None = None,
    seed: int = 0,
) -> Frame:
    """One frame of ``scene`` with labels and confidence filled.

    Args:
        scene: the toy scene.
        intrinsics: the camera.
        T_world_cam: [4, 4] pose, OpenCV axes.
        frame_id: id written into the frame (also seeds the noise with ``seed``).
        depth_noise: k of the depth noise std ``k * z^2`` (metres; 0 = exact depth).
        p_correct: probability an object keeps its label (None: perfect labels, confidence 1).
        seed: noise seed.
    """
    k = intrinsics
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    d_cam = np.stack([(u + 0.5 - k.cx) / k.fx, (v + 0.5 - k.cy) / k.fy, np.ones_like(u, dtype=float)], -1)
    d_cam = d_cam.reshape(-1, 3)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = d_cam @ R.T
    norms = np.linalg.norm(dirs, axis=1, keepdims=True)
    dist, labels, inst, color = scene.cast(np.broadcast_to(t, dirs.shape), dirs / norms)
    z = np.where(np.isfinite(dist), dist / norms[:, 0], 0.0)
    rng = np.random.default_rng([seed, frame_id])
    gt_depth = z.reshape(k.height, k.width).astype(np.float32)
    depth = gt_depth.copy()
    if depth_noise > 0:
        depth = np.where(depth > 0, depth + rng.normal(size=depth.shape) * depth_noise * depth**2, 0.0)
        depth = np.maximum(depth, 0.0).astype(np.float32)
    gt_labels = labels.reshape(k.height, k.width)
    instances = inst.reshape(k.height, k.width)
    seg = gt_labels.copy()
    conf = np.ones(seg.shape, np.float32)
    if p_correct is not None:
        conf[:] = p_correct
        for i in np.unique(instances[instances >= 0]):
            if rng.random() >= p_correct:
                region = instances == i
                wrong = [c for c in SemanticClass if c != gt_labels[region][0]]
                seg[region] = int(wrong[rng.integers(len(wrong))])
                conf[region] = (1.0 - p_correct) / 2.0
    rgb = np.rint(color.reshape(k.height, k.width, 3) * 255.0).astype(np.uint8)
    return Frame(
        rgb=rgb,
        depth=depth,
        intrinsics=k,
        T_world_cam=T_world_cam,
        labels=seg,
        confidence=conf,
        ground_truth=GroundTruth(gt_labels, instances, gt_depth),
        frame_id=frame_id,
    )


def toy_frames(
    n: int = 4,
    width: int = 64,
    height: int = 48,
    seed: int = 0,
    hfov_deg: float = 60.0,
    depth_noise: float = 0.0,
    p_correct: float | None = None,
) -> list[Frame]:
    """``n`` frames of :meth:`ToyScene.make` (``seed``) from :func:`toy_poses`."""
    scene = ToyScene.make(seed)
    k = CameraIntrinsics.from_fov(width, height, hfov_deg)
    return [
        render_toy_frame(scene, k, T, i, depth_noise=depth_noise, p_correct=p_correct, seed=seed)
        for i, T in enumerate(toy_poses(n))
    ]
