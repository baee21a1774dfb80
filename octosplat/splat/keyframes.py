"""Keyframes of the splatting map: frames kept on the CPU at the mapping resolution, and the choice
of which keyframe each mapping iteration optimises.

Every viewpoint becomes a keyframe (the paper's "Parallel Mapping"). For each new viewpoint a
mapping window is drawn as in the SGS-SLAM / SplaTAM code the paper builds on: the new keyframe,
the one before it and up to ``window - 2`` randomly chosen earlier keyframes that see part of the
new view. The iterations then cycle through the window in freshly shuffled orders, so every
member (the newest frame included) is optimised ``iterations / len(window)`` times, rounded up or
down; with 60 iterations and a full window of 24 the newest frame gets 2-3 iterations, on the
first viewpoints all of them. Shuffled cycles instead of independent draws keep the newest frame
from being skipped by chance (independent draws skip it 8 % of the time at 24 / 60).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.core.types import CameraIntrinsics, Frame, check_rigid
from octosplat.splat.objective import MappingTargets
from octosplat.splat.semantics import UNLABELLED

OVERLAP_SAMPLES = 1600
"""Pixels of the new keyframe projected into earlier ones to test overlap (SplaTAM's number)."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at a pose.

    Attributes:
        intrinsics: the camera (its width and height are the render size).
        T_world_cam: [4, 4] float64 camera-to-world transform, OpenCV axes.
    """

    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray

    def viewmat(self, device: torch.device | str = "cpu") -> Tensor:
        """[4, 4] float32 world-to-camera transform."""
        T = np.linalg.inv(self.T_world_cam)
        return torch.as_tensor(T, dtype=torch.float32, device=device)

    def K(self, device: torch.device | str = "cpu") -> Tensor:
        """[3, 3] float32 pixel intrinsics."""
        return torch.as_tensor(self.intrinsics.K, dtype=torch.float32, device=device)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates [M, 2] (continuous, pixel centres at +0.5) and camera z [M] of world
        points [M, 3]."""
        T = np.linalg.inv(self.T_world_cam)
        p = points @ T[:3, :3].T + T[:3, 3]
        z = p[:, 2]
        k = self.intrinsics
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([k.fx * p[:, 0] / z + k.cx, k.fy * p[:, 1] / z + k.cy], axis=1)
        return uv, z


def _downscale_rgb(rgb: np.ndarray, s: int) -> np.ndarray:
    h, w = rgb.shape[0] // s, rgb.shape[1] // s
    blocks = rgb[: h * s, : w * s].reshape(h, s, w, s, 3).astype(np.float32)
    return np.rint(blocks.mean(axis=(1, 3))).astype(np.uint8)


def _median_pixel(depth: np.ndarray, valid: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Per s x s block, the index (0 .. s*s-1) of the pixel holding the lower median valid depth,
    and whether the block has any valid depth."""
    h, w = depth.shape[0] // s, depth.shape[1] // s
    d = np.where(valid, depth, np.inf)[: h * s, : w * s]
    blocks = d.reshape(h, s, w, s).transpose(0, 2, 1, 3).reshape(h, w, s * s)
    order = np.argsort(blocks, axis=-1, kind="stable")
    count = np.isfinite(blocks).sum(-1)
    rank = np.maximum(count - 1, 0) // 2
    return np.take_along_axis(order, rank[..., None], axis=-1)[..., 0], count > 0


def _take_block(image: np.ndarray, index: np.ndarray, s: int) -> np.ndarray:
    h, w = index.shape
    blocks = image[: h * s, : w * s].reshape(h, s, w, s).transpose(0, 2, 1, 3).reshape(h, w, s * s)
    return np.take_along_axis(blocks, index[..., None], axis=-1)[..., 0]


@dataclass
class Keyframe:
    """One observation as the map keeps it: CPU tensors at the mapping resolution.

    Attributes:
        frame_id: the source frame's id.
        camera: intrinsics at the mapping resolution and the pose.
        rgb: [H, W, 3] uint8 colour (block average of the source pixels).
        depth: [H, W] float32 metres, 0 where there is no measurement in (0, max_range].
        labels: [H, W] int64 class ids, -1 where the frame had no segmentation.
        confidence: [H, W] float32 in [0, 1], 0 where unlabelled.
    """

    frame_id: int
    camera: Camera
    rgb: Tensor
    depth: Tensor
    labels: Tensor
    confidence: Tensor

    @classmethod
    def from_frame(cls, frame: Frame, downscale: int = 1, max_range: float | None = None) -> Keyframe:
        """Resample ``frame`` to 1 / ``downscale`` of its size.

        Colour is block-averaged. Depth, label and confidence of a block all come from one source
        pixel, the one with the (lower) median valid depth: no depth is mixed across an edge
        (no flying pixels), smooth surfaces are not biased, and labels stay consistent with the
        depth they describe. Rows and columns beyond a multiple of ``downscale`` are dropped;
        the intrinsics are divided by ``downscale`` exactly (pixel centres stay at +0.5).

        Raises:
            ValidationError: for a downscale below 1 or larger than the image.
        """
        s = int(downscale)
        if s < 1 or s > min(frame.width, frame.height):
            raise ValidationError(
                "downscale", downscale, f"an integer in [1, {min(frame.width, frame.height)}]"
            )
        valid = frame.valid_depth_mask(max_range)
        depth = np.where(valid, frame.depth, 0.0).astype(np.float32)
        if frame.labels is None:
            labels = np.full(depth.shape, UNLABELLED, dtype=np.int64)
            confidence = np.zeros(depth.shape, dtype=np.float32)
        else:
            labels, confidence = frame.labels, frame.confidence
        k = frame.intrinsics
        if s == 1:
            rgb = frame.rgb
            intr = k
        else:
            rgb = _downscale_rgb(frame.rgb, s)
            index, has_depth = _median_pixel(depth, valid, s)
            depth = np.where(has_depth, _take_block(depth, index, s), 0.0).astype(np.float32)
            labels = _take_block(labels, index, s)
            confidence = _take_block(confidence, index, s)
            h, w = depth.shape
            intr = CameraIntrinsics(w, h, k.fx / s, k.fy / s, min(k.cx / s, w), min(k.cy / s, h))
        return cls(
            frame_id=int(frame.frame_id),
            camera=Camera(intr, frame.T_world_cam.copy()),
            rgb=torch.from_numpy(np.ascontiguousarray(rgb)),
            depth=torch.from_numpy(np.ascontiguousarray(depth)),
            labels=torch.from_numpy(np.ascontiguousarray(labels, dtype=np.int64)),
            confidence=torch.from_numpy(np.ascontiguousarray(confidence, dtype=np.float32)),
        )

    @property
    def height(self) -> int:
        """H, rows at the mapping resolution."""
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        """W, columns at the mapping resolution."""
        return int(self.depth.shape[1])

    @property
    def num_valid_depth(self) -> int:
        """Pixels with a depth measurement in range."""
        return int((self.depth > 0).sum())

    def targets(self, device: torch.device | str = "cpu") -> MappingTargets:
        """The keyframe as float tensors on ``device`` (semantics are left to the backbone)."""
        depth = self.depth.to(device)
        labels = self.labels.to(device)
        return MappingTargets(
            rgb=self.rgb.to(device).float() / 255.0,
            depth=depth,
            valid_depth=depth > 0,
            labels=labels,
            confidence=self.confidence.to(device),
            labelled=labels >= 0,
        )

    def world_points(self, pixels: Tensor) -> Tensor:
        """[M, 3] float64 world points of ``pixels`` [M, 2] (v, u) at their depth."""
        v, u = pixels[:, 0].cpu(), pixels[:, 1].cpu()
        z = self.depth[v, u].double()
        k = self.camera.intrinsics
        x = (u.double() + 0.5 - k.cx) / k.fx * z
        y = (v.double() + 0.5 - k.cy) / k.fy * z
        T = torch.as_tensor(self.camera.T_world_cam, dtype=torch.float64)
        return torch.stack([x, y, z], dim=1) @ T[:3, :3].T + T[:3, 3]

    def overlap(self, points: np.ndarray) -> float:
        """Fraction of world ``points`` [M, 3] that project inside this keyframe in front of it."""
        if len(points) == 0:
            return 0.0
        uv, z = self.camera.project(points)
        k = self.camera.intrinsics
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < k.width) & (uv[:, 1] >= 0) & (uv[:, 1] < k.height)
        return float(inside.mean())

    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain values that rebuild the keyframe exactly."""
        k = self.camera.intrinsics
        return {
            "frame_id": self.frame_id,
            "intrinsics": [k.width, k.height, k.fx, k.fy, k.cx, k.cy],
            "T_world_cam": torch.from_numpy(self.camera.T_world_cam.copy()),
            "rgb": self.rgb.clone(),
            "depth": self.depth.clone(),
            "labels": self.labels.clone(),
            "confidence": self.confidence.clone(),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> Keyframe:
        """Rebuild a keyframe saved by :meth:`state_dict`."""
        w, h, fx, fy, cx, cy = state["intrinsics"]
        T = check_rigid(np.asarray(torch.as_tensor(state["T_world_cam"])), "keyframe.T_world_cam")
        return cls(
            frame_id=int(state["frame_id"]),
            camera=Camera(CameraIntrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy)), T),
            rgb=torch.as_tensor(state["rgb"]).to(torch.uint8),
            depth=torch.as_tensor(state["depth"]).float(),
            labels=torch.as_tensor(state["labels"]).long(),
            confidence=torch.as_tensor(state["confidence"]).float(),
        )


def mapping_window(keyframes: Sequence[Keyframe], size: int, rng: np.random.Generator) -> list[int]:
    """Indices of the keyframes optimised for the newest one (the last of ``keyframes``).

    The newest keyframe, the one before it, and up to ``size - 2`` random earlier keyframes that
    overlap the newest view. ``size <= 0`` takes every keyframe.
    """
    n = len(keyframes)
    if n == 0 or size <= 0:
        return list(range(n))
    current = keyframes[-1]
    window = [n - 1] + ([n - 2] if n >= 2 and size >= 2 else [])
    if size > 2 and n > 2:
        valid = torch.nonzero(current.depth > 0)
        pick = rng.choice(len(valid), size=min(OVERLAP_SAMPLES, len(valid)), replace=False)
        points = current.world_points(valid[torch.from_numpy(pick)]).numpy()
        candidates = [i for i in range(n - 2) if keyframes[i].overlap(points) > 0.0]
        if len(candidates) > size - 2:
            candidates = sorted(rng.choice(candidates, size=size - 2, replace=False).tolist())
        window += candidates
    return window


def iteration_order(window: Sequence[int], rng: np.random.Generator) -> list[int]:
    """One shuffled cycle through ``window`` (the mapping iterations consume these in turn)."""
    return [int(window[i]) for i in rng.permutation(len(window))]
