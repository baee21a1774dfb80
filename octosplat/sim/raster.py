"""The simulator camera's visibility pass by z-buffer rasterisation (compiled C++/OpenMP,
``raster_kernel.cpp``): per pixel-centre ray the nearest triangle and the hit's distance,
barycentrics and face normal, the same output as Open3D's ``RaycastingScene.cast_rays``.

It computes visibility only; :mod:`octosplat.sim.render` shades the hits and keeps the Open3D
ray cast as the reference backend that the tests compare this one against.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from octosplat.core import native
from octosplat.core.types import CameraIntrinsics

log = logging.getLogger(__name__)

KERNEL_NAME = "sim_raster"
KERNEL_SOURCES = [Path(__file__).parent / "raster_kernel.cpp"]
_KERNEL = native.OptionalKernel(
    KERNEL_NAME, KERNEL_SOURCES, "simulator rasterisation kernel unavailable, ray casting instead", log
)


def build_native():
    """Compile (or load from the cache) the simulator's rasterisation kernel."""
    return _KERNEL.build()


def kernel():
    """The compiled rasterisation kernel, or None when it cannot be built (logged once)."""
    return _KERNEL.get()


def kernel_error() -> str:
    """Why the kernel did not build ('' when it did or was not tried)."""
    return _KERNEL.error


BLOCK = 64
"""Consecutive triangles culled together by their bounding box (a mesh lists an object's triangles
together, so a block is mostly one leaf, fruit or stem)."""


class Rasterizer:
    """Rasterises one triangle mesh, whose vertices may move between frames (plant sway).

    Args:
        vertices: [V, 3] world positions, metres.
        triangles: [T, 3] vertex indices (any integer dtype).
        threads: OpenMP threads (0: all of ``torch.get_num_threads()``).

    Raises:
        RuntimeError: when the kernel cannot be built.
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, threads: int = 0) -> None:
        self._kernel = kernel()
        if self._kernel is None:
            raise RuntimeError(f"the simulator's rasterisation kernel is unavailable: {_KERNEL.error}")
        self.threads = int(threads)
        self._triangles = torch.from_numpy(np.ascontiguousarray(triangles, np.int32))
        self.set_vertices(vertices)

    def set_vertices(self, vertices: np.ndarray) -> None:
        """Move the vertices [V, 3] (the triangles stay)."""
        self._vertices = torch.from_numpy(np.ascontiguousarray(vertices, np.float32))
        self._bounds = self._kernel.block_bounds(self._vertices, self._triangles, BLOCK, self._threads())

    def _threads(self) -> int:
        return self.threads if self.threads > 0 else max(1, torch.get_num_threads())

    def cast(
        self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the pixel-centre rays of the camera hit, row-major (P = height * width).

        The ray of pixel (u, v) is ``R @ [(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1]`` from the
        camera centre, as in :func:`octosplat.sim.render.camera_rays`; surfaces are two-sided.

        Args:
            intrinsics: the pinhole camera.
            T_world_cam: [4, 4] camera pose (OpenCV axes to world), already validated.

        Returns:
            t_hit [P] float32 z-depth (inf on a miss), primitive [P] int32 triangle (-1 on a miss),
            normals [P, 3] float32 unit face normals ``(v1 - v0) x (v2 - v0)`` in world axes,
            uvs [P, 2] float32 barycentric coordinates of vertices 1 and 2.
        """
        k = intrinsics
        R = torch.from_numpy(np.ascontiguousarray(T_world_cam[:3, :3], np.float64))
        o = torch.from_numpy(np.ascontiguousarray(T_world_cam[:3, 3], np.float64))
        out = self._kernel.raster_cast(
            self._vertices,
            self._triangles,
            self._bounds,
            BLOCK,
            R,
            o,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            k.width,
            k.height,
            self._threads(),
        )
        t_hit, prim, normals, uvs = (a.numpy() for a in out)
        return t_hit, prim, normals, uvs
