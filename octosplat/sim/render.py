"""Pinhole camera rendering of a :class:`~octosplat.sim.world.WorldMesh`: RGB, metric z-depth,
instance ids and semantic classes, noise-free.

A frame is a visibility pass, then shading. Visibility (``backend``) is ``raster``, the compiled
z-buffer rasteriser of :mod:`octosplat.sim.raster`, or ``raycast``, Open3D's ``RaycastingScene``
(the reference; both give the same per-pixel hits). Lighting is a sun plus a sky dome; sun
shadows and sky visibility are baked once per vertex (a few occlusion rays each).
Rays are ``R @ [(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1]``: their length along the optical
axis is 1, so the hit distance is the z-depth directly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import torch

from octosplat.core import native
from octosplat.core.errors import ValidationError
from octosplat.core.types import CameraIntrinsics, check_rigid
from octosplat.sim import raster
from octosplat.sim.world import WorldMesh

log = logging.getLogger(__name__)

BACKENDS = ("raster", "raycast")
"""Visibility passes: ``raster`` (compiled z-buffer rasteriser), ``raycast`` (Open3D, the reference)."""
DEFAULT_BACKEND = "raster"


def check_backend(backend: str, field: str = "backend") -> str:
    """``backend`` if it is one of :data:`BACKENDS`.

    Raises:
        ValidationError: naming ``field`` otherwise.
    """
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ValidationError(field, backend, f"one of {', '.join(BACKENDS)}")
    return backend


@dataclass(frozen=True)
class Lighting:
    """Sun and sky.

    Attributes:
        sun_elevation_deg: sun height above the horizon, degrees.
        sun_azimuth_deg: sun azimuth from world +x towards +y, degrees.
        sun: direct sunlight intensity (albedo 1 facing the sun renders ``sun + ambient``).
        ambient: sky light on a surface that sees the whole sky.
        sky_zenith: colour of the sky straight up (rays that hit nothing).
        sky_horizon: colour of the sky at the horizon.
        sky_rays: occlusion rays per triangle for the baked sky visibility.
    """

    sun_elevation_deg: float = 60.0
    sun_azimuth_deg: float = 35.0
    sun: float = 0.9
    ambient: float = 0.55
    sky_zenith: tuple[float, float, float] = (0.62, 0.72, 0.86)
    sky_horizon: tuple[float, float, float] = (0.86, 0.88, 0.90)
    sky_rays: int = 6

    @property
    def sun_direction(self) -> np.ndarray:
        """[3] float32 unit vector from a surface towards the sun (world frame)."""
        e, a = np.deg2rad(self.sun_elevation_deg), np.deg2rad(self.sun_azimuth_deg)
        return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], np.float32)


@dataclass
class RenderResult:
    """One noise-free camera image.

    Attributes:
        rgb: [H, W, 3] uint8 colour.
        depth: [H, W] float32 z-depth in metres, 0 where the ray hit nothing.
        instances: [H, W] int64 instance id, -1 where the ray hit nothing.
        labels: [H, W] int64 semantic class (background where nothing was hit).
    """

    rgb: np.ndarray
    depth: np.ndarray
    instances: np.ndarray
    labels: np.ndarray


def camera_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """[H * W, 3] float32 ray directions in camera axes (OpenCV), z component 1, row-major."""
    k = intrinsics
    u = (np.arange(k.width, dtype=np.float64) + 0.5 - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float64) + 0.5 - k.cy) / k.fy
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1).astype(np.float32)


class Renderer:
    """Renders a world mesh for any pinhole camera.

    Args:
        mesh: the scene geometry and its per-triangle attributes.
        lighting: sun and sky.
        seed: seeds the baked-lighting ray directions.
        backend: the visibility pass of :meth:`render` and :meth:`cast` (one of :data:`BACKENDS`);
            ``raster`` falls back to ``raycast``, with a logged warning, where its kernel does
            not build.

    Raises:
        ValidationError: naming ``backend`` for an unknown one.
    """

    def __init__(
        self,
        mesh: WorldMesh,
        lighting: Lighting | None = None,
        seed: int = 0,
        backend: str = DEFAULT_BACKEND,
    ) -> None:
        self.mesh = mesh
        self.lighting = lighting or Lighting()
        self.backend = check_backend(backend)
        self._sun = self.lighting.sun_direction
        self._rays_cache: dict[CameraIntrinsics, np.ndarray] = {}
        self._vertices = np.asarray(mesh.vertices, np.float32)
        self._scene: o3d.t.geometry.RaycastingScene | None = None
        self._rasterizer: raster.Rasterizer | None = None
        self._bake(np.random.default_rng([seed, 3]))

    # -- geometry ------------------------------------------------------------------------------
    def _build_scene(self, vertices: np.ndarray) -> o3d.t.geometry.RaycastingScene:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(self.mesh.triangles, np.uint32)),
        )
        return scene

    def set_vertices(self, vertices: np.ndarray) -> None:
        """Move the vertices [V, 3] (plant sway); the baked lighting is kept."""
        self._vertices = np.asarray(vertices, np.float32)
        self._scene = None  # rebuilt when next needed: the rasteriser needs no acceleration structure
        if self._rasterizer is not None:
            self._rasterizer.set_vertices(self._vertices)

    @property
    def raycasting_scene(self) -> o3d.t.geometry.RaycastingScene:
        """The Open3D scene of the current geometry (for distance and visibility queries)."""
        if self._scene is None:
            self._scene = self._build_scene(self._vertices)
        return self._scene

    def _raster(self) -> raster.Rasterizer | None:
        """The rasteriser, or None where its kernel does not build (logged once)."""
        if self._rasterizer is None and raster.kernel() is not None:
            self._rasterizer = raster.Rasterizer(self._vertices, self.mesh.triangles)
        return self._rasterizer

    def _bake(self, rng: np.random.Generator) -> None:
        """Per-vertex sun visibility (three jittered rays) and sky visibility (cosine-weighted)."""
        m, L = self.mesh, self.lighting
        vn = m.vertex_normals
        up_side = np.where(vn[:, 2:3] < 0, -vn, vn)  # two-sided surfaces: bake the upper side
        origin = (m.vertices + 2e-3 * up_side).astype(np.float32)
        V = len(origin)
        sun_dirs = self._sun[None, None] + 0.03 * rng.standard_normal((V, 3, 3)).astype(np.float32)
        rays = np.concatenate([np.repeat(origin[:, None], 3, 1), sun_dirs], axis=2).reshape(-1, 6)
        sun_vis = 1.0 - self._occluded(rays).reshape(V, 3).mean(axis=1)
        k = L.sky_rays
        r1, r2 = rng.random((V, k)), rng.random((V, k))
        phi, s = 2 * np.pi * r1, np.sqrt(r2)
        sky_dirs = np.stack([s * np.cos(phi), s * np.sin(phi), np.sqrt(1 - r2)], axis=2).astype(np.float32)
        rays = np.concatenate([np.repeat(origin[:, None], k, 1), sky_dirs], axis=2).reshape(-1, 6)
        sky_vis = 1.0 - self._occluded(rays).reshape(V, k).mean(axis=1)
        albedo = m.vertex_albedo
        ti = m.tri_instance
        self.tables = ShadingTables(
            ambient=(albedo * (L.ambient * (0.35 + 0.65 * sky_vis))[:, None]).astype(np.float32),
            direct=(albedo * (L.sun * sun_vis)[:, None]).astype(np.float32),
            sun_vis=sun_vis.astype(np.float32),
            vertex_normals=vn.astype(np.float32),
            transl=m.instance_translucency[ti].astype(np.float32),
            gloss=m.instance_gloss[ti].astype(np.float32),
            smooth=m.instance_smooth[ti].astype(np.uint8),
            grain=m.instance_grain[ti].astype(np.float32),
            triangles=m.triangles.astype(np.int32),
            instance=ti.astype(np.int32),
            klass=m.instance_class[ti].astype(np.int64),
            sun=self._sun.astype(np.float32),
        )
        self._tables_torch = tuple(torch.from_numpy(a) for a in self.tables.packed()) + (
            torch.from_numpy(self.tables.sun),
        )
        self._sky_torch = (
            torch.tensor(L.sky_zenith, dtype=torch.float32),
            torch.tensor(L.sky_horizon, dtype=torch.float32),
        )

    def _occluded(self, rays: np.ndarray) -> np.ndarray:
        hit = self.raycasting_scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=50.0)
        return hit.numpy().astype(np.float32)

    # -- rendering -----------------------------------------------------------------------------
    def _rays(self, intrinsics: CameraIntrinsics) -> np.ndarray:
        rays = self._rays_cache.get(intrinsics)
        if rays is None:
            if len(self._rays_cache) > 8:
                self._rays_cache.clear()
            rays = self._rays_cache[intrinsics] = camera_rays(intrinsics)
        return rays

    def render(
        self,
        intrinsics: CameraIntrinsics,
        T_world_cam: np.ndarray,
        native: bool | None = None,
        backend: str | None = None,
    ) -> RenderResult:
        """Render the camera ``intrinsics`` at ``T_world_cam`` [4, 4] (OpenCV axes to world).

        Args:
            intrinsics: the pinhole camera.
            T_world_cam: camera pose.
            native: shade and make rays with the compiled kernel (True), the numpy reference
                (False) or the kernel when it builds (None).
            backend: the visibility pass (one of :data:`BACKENDS`; None: the renderer's own).

        Raises:
            ValidationError: naming ``intrinsics``, ``T_world_cam`` or ``backend`` when malformed.
        """
        rays, hits = self.cast(intrinsics, T_world_cam, native, backend)
        rgb, depth, inst, labels = self.shade(rays, hits, native)
        H, W = intrinsics.height, intrinsics.width
        return RenderResult(
            rgb.reshape(H, W, 3), depth.reshape(H, W), inst.reshape(H, W), labels.reshape(H, W)
        )

    def cast(
        self,
        intrinsics: CameraIntrinsics,
        T_world_cam: np.ndarray,
        native: bool | None = None,
        backend: str | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Rays [P, 6] of the camera (P = H * W, row-major) and what they hit, as Open3D's
        ``cast_rays`` reports it: t_hit [P] float32 z-depth (inf for none), triangle [P] int32 (-1
        for none), unit face normal ``(v1 - v0) x (v2 - v0)`` [P, 3], barycentric uv [P, 2] of
        vertices 1 and 2; by the visibility pass ``backend`` (None: the renderer's own)."""
        if not isinstance(intrinsics, CameraIntrinsics):
            raise ValidationError("intrinsics", type(intrinsics).__name__, "a CameraIntrinsics")
        T = check_rigid(T_world_cam, "T_world_cam")
        backend = self.backend if backend is None else check_backend(backend)
        kernel = _pick_kernel(native)
        dirs = self._rays(intrinsics)
        R, origin = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        if kernel is not None:
            rays = kernel.make_rays(
                torch.from_numpy(dirs), torch.from_numpy(R), torch.from_numpy(origin)
            ).numpy()
        else:
            rays = make_rays_reference(dirs, R, origin)
        rasterizer = self._raster() if backend == "raster" else None
        if rasterizer is not None:
            return rays, rasterizer.cast(intrinsics, T)
        out = self.raycasting_scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        hits = (
            out["t_hit"].numpy(),
            out["primitive_ids"].numpy().view(np.int32),
            out["primitive_normals"].numpy(),
            out["primitive_uvs"].numpy(),
        )
        return rays, hits

    def shade(
        self, rays: np.ndarray, hits: tuple[np.ndarray, ...], native: bool | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flat rgb [P, 3] uint8, depth [P], instances [P] and labels [P] of cast rays."""
        kernel = _pick_kernel(native)
        if kernel is None:
            return shade_reference(*hits, rays, self.tables, self.lighting)
        res = kernel.shade(
            *(torch.from_numpy(np.ascontiguousarray(a)) for a in hits),
            torch.from_numpy(rays),
            *self._tables_torch,
            float(self.lighting.sun),
            *self._sky_torch,
        )
        rgb, depth, inst, labels = (r.numpy() for r in res)
        return rgb, depth, inst, labels


@dataclass
class ShadingTables:
    """Shading inputs baked once per world: lighting per vertex, material per triangle.

    Attributes:
        ambient: [V, 3] float32 sky-lit colour (albedo x ambient x sky visibility).
        direct: [V, 3] float32 sun-lit colour facing the sun (albedo x sun x sun visibility).
        sun_vis: [V] float32 fraction of the sun reaching the vertex.
        vertex_normals: [V, 3] float32 unit vertex normals.
        transl: [T] float32 share of the light passing to the unlit side.
        gloss: [T] float32 specular strength.
        smooth: [T] uint8 1 where vertex normals are interpolated.
        grain: [T] float32 amplitude of the per-pixel surface grain (0 for none).
        triangles: [T, 3] int32 vertex indices.
        instance: [T] int32 instance id.
        klass: [T] int64 semantic class.
        sun: [3] float32 unit vector towards the sun.
    """

    ambient: np.ndarray
    direct: np.ndarray
    sun_vis: np.ndarray
    vertex_normals: np.ndarray
    transl: np.ndarray
    gloss: np.ndarray
    smooth: np.ndarray
    grain: np.ndarray
    triangles: np.ndarray
    instance: np.ndarray
    klass: np.ndarray
    sun: np.ndarray

    def packed(self) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's layout: vertex table [V, 12] float32 (sky-lit colour, sun-lit colour,
        normal, sun visibility, 2 unused) and triangle table [T, 8] int32 (vertices, instance,
        class | smooth << 8, float bits of translucency, gloss, grain)."""
        V, T = len(self.ambient), len(self.triangles)
        vt = np.zeros((V, 12), np.float32)
        vt[:, 0:3], vt[:, 3:6], vt[:, 6:9], vt[:, 9] = (
            self.ambient,
            self.direct,
            self.vertex_normals,
            self.sun_vis,
        )
        tt = np.zeros((T, 8), np.int32)
        tt[:, 0:3], tt[:, 3] = self.triangles, self.instance
        tt[:, 4] = self.klass.astype(np.int32) | (self.smooth.astype(np.int32) << 8)
        for col, a in ((5, self.transl), (6, self.gloss), (7, self.grain)):
            tt[:, col] = np.ascontiguousarray(a, np.float32).view(np.int32)
        return vt, tt


def make_rays_reference(dirs_cam: np.ndarray, R: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """[P, 6] float32 rays: ``origin`` [3] and ``R`` [3, 3] applied to ``dirs_cam`` [P, 3]."""
    rays = np.empty((len(dirs_cam), 6), np.float32)
    rays[:, :3] = origin
    for k in range(3):  # column sums, not a BLAS call: tall-skinny sgemm stalls on busy machines
        rays[:, 3 + k] = dirs_cam[:, 0] * R[k, 0] + dirs_cam[:, 1] * R[k, 1] + dirs_cam[:, 2] * R[k, 2]
    return rays


def cell_noise(points: np.ndarray, scale: float) -> np.ndarray:
    """[N] float32 value in [-0.5, 0.5] of the ``scale``-metre grid cell of each point [N, 3]
    (the integer hash the kernel uses)."""
    cells = np.floor(points / scale).astype(np.int32).astype(np.uint32)
    with np.errstate(over="ignore"):
        h = (
            (cells[:, 0] * np.uint32(73856093))
            ^ (cells[:, 1] * np.uint32(19349663))
            ^ (cells[:, 2] * np.uint32(83492791))
        )
        h ^= h >> np.uint32(13)
        h *= np.uint32(0x5BD1E995)
        h ^= h >> np.uint32(15)
    return ((h & np.uint32(0xFFFF)).astype(np.float32) / np.float32(65535.0) - np.float32(0.5)).astype(
        np.float32
    )


def grain_factor(points: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """[N] float32 surface-grain factor in [1 - a, 1 + a]: cell noise on a 2 mm grid."""
    return np.float32(1.0) + np.float32(2.0) * amplitude * cell_noise(points, 0.002)


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[..., 0] + a[:, 1] * b[..., 1] + a[:, 2] * b[..., 2]


def shade_reference(
    t_hit: np.ndarray,
    prim: np.ndarray,
    normals: np.ndarray,
    uvs: np.ndarray,
    rays: np.ndarray,
    tables: ShadingTables,
    lighting: Lighting,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shade ray-cast hits (the slow, obvious version of the compiled kernel).

    Args:
        t_hit: [P] float32 hit distance along each ray (inf for a miss) = z-depth.
        prim: [P] int32 hit triangle (-1 for a miss).
        normals: [P, 3] float32 face normals of the hit triangles.
        uvs: [P, 2] float32 barycentric coordinates of vertices 1 and 2.
        rays: [P, 6] float32 origins and world directions.
        tables: the per-triangle shading tables.
        lighting: sun and sky.

    Returns:
        rgb [P, 3] uint8, depth [P] float32 (0 on a miss), instances [P] int64 (-1 on a miss),
        labels [P] int64 (background on a miss).
    """
    P = len(t_hit)
    hit = (prim >= 0) & np.isfinite(t_hit)
    idx = np.flatnonzero(hit)
    p = prim[idx].astype(np.int64)
    d = rays[idx, 3:]
    tri = tables.triangles[p].astype(np.int64)
    u, v = uvs[idx, :1], uvs[idx, 1:]
    w = 1.0 - u - v

    def interp(a: np.ndarray) -> np.ndarray:
        a = a[:, None] if a.ndim == 1 else a
        return w * a[tri[:, 0]] + u * a[tri[:, 1]] + v * a[tri[:, 2]]

    n = normals[idx].copy()
    n[_dot3(n, d) > 0] *= -1.0  # two-sided: the side the camera sees
    s = np.flatnonzero(tables.smooth[p])
    if len(s):  # interpolated vertex normals (closed fruit surfaces)
        ns = interp(tables.vertex_normals)[s]
        length = np.sqrt(_dot3(ns, ns))[:, None]
        n[s] = np.where(length > 1e-12, ns / np.maximum(length, 1e-12), n[s])
    sun = tables.sun
    ndotl = _dot3(n, sun)
    light = np.maximum(ndotl, 0.0) + tables.transl[p] * np.maximum(-ndotl, 0.0)
    col = interp(tables.ambient) + interp(tables.direct) * light[:, None]
    gr = tables.grain[p]
    k = np.flatnonzero(gr > 0)
    if len(k):
        t = t_hit[idx[k]].astype(np.float64)[:, None]
        pts = rays[idx[k], :3].astype(np.float64) + t * d[k].astype(np.float64)
        col[k] *= grain_factor(pts, gr[k])[:, None]
    g = np.flatnonzero(tables.gloss[p] > 0)
    if len(g):  # Blinn-Phong highlight where the sun reaches
        view = d[g] / np.sqrt(_dot3(d[g], d[g]))[:, None]
        h = sun[None] - view
        hl = np.sqrt(_dot3(h, h))
        nh = np.where(hl > 1e-12, _dot3(n[g], h) / np.maximum(hl, 1e-12), 0.0)
        vis = interp(tables.sun_vis)[g, 0]
        spec = tables.gloss[p[g]] * vis * np.maximum(nh, 0.0) ** 40 * lighting.sun
        col[g] += spec[:, None]
    rgb = np.empty((P, 3), np.float32)
    rgb[idx] = col
    miss = np.flatnonzero(~hit)
    if len(miss):
        dm = rays[miss, 3:]
        up = np.sqrt(np.clip(dm[:, 2] / np.sqrt(_dot3(dm, dm)), 0.0, 1.0))[:, None]
        zen = np.asarray(lighting.sky_zenith, np.float32)
        hor = np.asarray(lighting.sky_horizon, np.float32)
        rgb[miss] = hor + (zen - hor) * up
    rgb8 = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    depth = np.zeros(P, np.float32)
    depth[idx] = t_hit[idx]
    inst = np.full(P, -1, np.int64)
    inst[idx] = tables.instance[p]
    labels = np.zeros(P, np.int64)
    labels[idx] = tables.klass[p]
    return rgb8, depth, inst, labels


KERNEL_NAME = "sim_shade"
KERNEL_SOURCES = [Path(__file__).parent / "shade_kernel.cpp"]
_KERNEL = native.OptionalKernel(
    KERNEL_NAME, KERNEL_SOURCES, "simulator shading kernel unavailable, using the numpy path", log
)


def build_native():
    """Compile (or load from the cache) the simulator's shading kernel."""
    return _KERNEL.build()


def _pick_kernel(native: bool | None):
    """The kernel for ``native`` = True (required), None (if it builds) or False (never)."""
    if native is False:
        return None
    kernel = _kernel()
    if native and kernel is None:
        raise RuntimeError(f"the simulator's shading kernel is unavailable: {_KERNEL.error}")
    return kernel


def _kernel():
    """The compiled shading kernel, or None when it cannot be built (logged once)."""
    return _KERNEL.get()
