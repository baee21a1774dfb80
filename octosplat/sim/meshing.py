"""Triangle-mesh building blocks of the procedural greenhouse: tubes, leaf blades, closed fruit
surfaces, closed-mesh volume and area-weighted surface sampling. Pure numpy; knows no plants.

Every builder is batched (``B`` parts of the same topology at once) so that a whole plant's
leaves or stems are made in a handful of array operations. Coordinates are metres in whatever
frame the caller passes (the simulator uses its world frame: z up).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """A triangle mesh.

    Attributes:
        vertices: [V, 3] float64 positions, metres.
        triangles: [T, 3] int64 vertex indices; closed meshes are wound counter-clockwise seen
            from outside (normals point out).
    """

    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def num_triangles(self) -> int:
        """Number of triangles T."""
        return int(len(self.triangles))

    def transformed(self, T: np.ndarray) -> Mesh:
        """This mesh moved by the rigid transform ``T`` [4, 4]."""
        return Mesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.triangles)


def grid_triangles(rows: int, cols: int, wrap: bool = False) -> np.ndarray:
    """Triangles [2 * (rows - 1) * C, 3] of a ``rows`` x ``cols`` vertex grid (row-major).

    Args:
        rows: vertex rows.
        cols: vertex columns.
        wrap: connect the last column to the first (a tube); then C = cols, else cols - 1.
    """
    r = np.arange(rows - 1)[:, None]
    c = np.arange(cols if wrap else cols - 1)[None, :]
    c1 = (c + 1) % cols
    a, b = r * cols + c, r * cols + c1
    d, e = (r + 1) * cols + c, (r + 1) * cols + c1
    t1 = np.stack([a, b, e], axis=-1).reshape(-1, 3)
    t2 = np.stack([a, e, d], axis=-1).reshape(-1, 3)
    return np.concatenate([t1, t2]).astype(np.int64)


def batch(vertices: np.ndarray, triangles: np.ndarray) -> Mesh:
    """One mesh from ``B`` parts sharing a topology: ``vertices`` [B, V, 3], ``triangles`` [T, 3]."""
    B, V = vertices.shape[:2]
    tris = (triangles[None] + (np.arange(B) * V)[:, None, None]).reshape(-1, 3)
    return Mesh(vertices.reshape(-1, 3).astype(np.float64), tris)


def concat(meshes: list[Mesh]) -> Mesh:
    """All ``meshes`` as one (indices offset)."""
    if not meshes:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]),
    )


# ----------------------------------------------------------------------------- frames


def orthonormal_frame(axis: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Right-handed frames [B, 3, 3] whose third column is the unit ``axis`` [B, 3].

    The first column is perpendicular to ``axis`` and as close to ``up`` (default world +z) as
    possible; where ``axis`` is parallel to ``up`` the world x axis is used instead.
    """
    axis = np.atleast_2d(np.asarray(axis, np.float64))
    z = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    ref = np.broadcast_to(np.array([0.0, 0.0, 1.0]) if up is None else up, z.shape).copy()
    parallel = np.abs(np.sum(ref * z, axis=1)) > 0.99
    ref[parallel] = [1.0, 0.0, 0.0]
    x = ref - np.sum(ref * z, axis=1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def rotation_z(angle: float | np.ndarray) -> np.ndarray:
    """Rotations [..., 3, 3] about +z by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations [B, 3, 3] about unit ``axis`` [B, 3] by ``angle`` [B] radians (Rodrigues)."""
    axis = np.atleast_2d(axis)
    k = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    K = np.zeros((len(k), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    a = np.asarray(angle, np.float64).reshape(-1, 1, 1)
    return np.eye(3)[None] + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


# ----------------------------------------------------------------------------- primitives


def tubes(paths: np.ndarray, radii: np.ndarray, sides: int = 6) -> Mesh:
    """Open tubes (stems, petioles, peduncles) along polylines, with parallel-transport frames.

    Args:
        paths: [B, N, 3] polyline points, metres (N >= 2).
        radii: [B, N] radius at each point, metres.
        sides: vertices per ring.

    Returns:
        One mesh of B * N * sides vertices.
    """
    paths = np.asarray(paths, np.float64)
    B, N, _ = paths.shape
    tangents = np.gradient(paths, axis=1)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=2, keepdims=True), 1e-12)
    normal = orthonormal_frame(tangents[:, 0])[:, :, 0]
    normals = np.empty_like(paths)
    for i in range(N):  # parallel transport: remove the tangential part, renormalise
        t = tangents[:, i]
        normal = normal - np.sum(normal * t, axis=1, keepdims=True) * t
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        normals[:, i] = normal
    binormals = np.cross(tangents, normals)
    a = 2.0 * np.pi * np.arange(sides) / sides
    ring = (
        np.cos(a)[None, None, :, None] * normals[:, :, None]
        + np.sin(a)[None, None, :, None] * (binormals[:, :, None])
    )
    verts = paths[:, :, None] + np.asarray(radii)[:, :, None, None] * ring
    return batch(verts.reshape(B, N * sides, 3), grid_triangles(N, sides, wrap=True))


def leaf_blades(
    frames: np.ndarray,
    origins: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    droop: np.ndarray,
    fold: np.ndarray,
    twist: np.ndarray,
    ns: int = 8,
    nt: int = 5,
    taper: tuple[float, float] = (0.55, 1.0),
) -> Mesh:
    """Thin curved single-sheet leaf blades (ovate, pointed tip) in a batch.

    Each blade lies in the plane of its frame's first two axes: it grows along axis 0 (the
    midrib), spreads along axis 1, and axis 2 is the upper-side normal. The midrib bends towards
    -axis 2 by ``droop`` radians over its length, the blade folds upwards by ``fold`` (V shape)
    and twists about the midrib by ``twist`` radians at the tip.

    Args:
        frames: [B, 3, 3] blade frames (columns: midrib, across, normal).
        origins: [B, 3] blade base (petiole junction), metres.
        length: [B] midrib length, metres.
        width: [B] maximum blade width, metres.
        droop: [B] midrib curvature, radians over the blade.
        fold: [B] upward fold of the blade edges as a fraction of the half width.
        twist: [B] twist about the midrib at the tip, radians.
        ns: vertex rows along the midrib.
        nt: vertices across the blade (odd puts a vertex row on the midrib).
        taper: exponents (p, q) of the width profile s^p (1 - s)^q; p/(p+q) is where it is widest.

    Returns:
        One mesh of B * ns * nt vertices.
    """
    s = np.linspace(0.0, 1.0, ns)
    t = np.linspace(-1.0, 1.0, nt)
    p, q = taper
    prof = s**p * (1.0 - s) ** q
    prof = prof / prof.max()
    prof = np.maximum(prof, 0.04)  # keep a sliver at base and tip: no degenerate triangles
    L, Wd = np.asarray(length)[:, None], np.asarray(width)[:, None]
    ang = np.asarray(droop)[:, None] * s[None]  # midrib tangent angle below axis 0
    # arc-length integration of the bent midrib (trapezoid on the grid)
    ds = np.diff(s)[None] * L
    ca, sa = np.cos(ang), np.sin(ang)
    mx = np.concatenate([np.zeros((len(L), 1)), np.cumsum(0.5 * (ca[:, 1:] + ca[:, :-1]) * ds, 1)], 1)
    mz = -np.concatenate([np.zeros((len(L), 1)), np.cumsum(0.5 * (sa[:, 1:] + sa[:, :-1]) * ds, 1)], 1)
    half = 0.5 * Wd * prof[None]  # [B, ns]
    tw = np.asarray(twist)[:, None] * s[None]
    across = half[:, :, None] * t[None, None, :]  # [B, ns, nt]
    lift = np.asarray(fold)[:, None, None] * half[:, :, None] * t[None, None, :] ** 2
    # local coords: x along the blade, y across, z up; twist rotates (y, z) about the midrib
    lx = np.broadcast_to(mx[:, :, None], across.shape)
    ly = across * np.cos(tw)[:, :, None] - lift * np.sin(tw)[:, :, None]
    lz = mz[:, :, None] + across * np.sin(tw)[:, :, None] + lift * np.cos(tw)[:, :, None]
    local = np.stack([lx, ly, lz], axis=-1).reshape(len(L), ns * nt, 3)
    verts = origins[:, None, :] + np.einsum("bij,bvj->bvi", frames, local)
    return batch(verts, grid_triangles(ns, nt))


@dataclass(frozen=True)
class SphereTemplate:
    """A closed UV sphere: unit directions and outward-wound triangles.

    Attributes:
        directions: [V, 3] unit vectors; vertex 0 is the +z pole, vertex V-1 the -z pole.
        theta: [V] polar angle from +z, radians.
        phi: [V] azimuth, radians.
        triangles: [T, 3] int64, counter-clockwise seen from outside.
    """

    directions: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    triangles: np.ndarray


def sphere_template(n_lon: int = 24, n_lat: int = 12) -> SphereTemplate:
    """A closed UV sphere with ``n_lon`` meridians and ``n_lat`` latitude bands."""
    th = np.pi * np.arange(1, n_lat) / n_lat
    ph = 2.0 * np.pi * np.arange(n_lon) / n_lon
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    theta = np.concatenate([[0.0], TH.ravel(), [np.pi]])
    phi = np.concatenate([[0.0], PH.ravel(), [0.0]])
    dirs = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    rings = n_lat - 1
    body = grid_triangles(rings, n_lon, wrap=True) + 1
    # grid_triangles winds (a, b, e) with b the next azimuth and e the next ring (further from
    # +z): that is counter-clockwise seen from outside only after swapping b and e
    body = body[:, [0, 2, 1]]
    j = np.arange(n_lon)
    top = np.stack([np.zeros(n_lon, np.int64), 1 + j, 1 + (j + 1) % n_lon], 1)
    last = len(theta) - 1
    base = 1 + (rings - 1) * n_lon
    bottom = np.stack([np.full(n_lon, last), base + (j + 1) % n_lon, base + j], 1)
    tris = np.concatenate([top, body, bottom]).astype(np.int64)
    return SphereTemplate(dirs, theta, phi, tris)


def deformed_ellipsoids(
    template: SphereTemplate,
    centers: np.ndarray,
    rotations: np.ndarray,
    radii: np.ndarray,
    radial: np.ndarray | None = None,
) -> Mesh:
    """Closed star-shaped fruit surfaces: ellipsoids scaled by a radial factor, in a batch.

    A template direction ``d`` becomes ``center + R @ (radial(d) * radii * d)``; with a positive
    ``radial`` the surface stays closed and free of self-intersections.

    Args:
        template: the sphere topology.
        centers: [B, 3] centres, metres.
        rotations: [B, 3, 3] body-to-world rotations (body +z is the fruit's axis).
        radii: [B, 3] semi-axes along body x, y, z, metres.
        radial: [B, V] positive radial factor per template vertex, or None for plain ellipsoids.
    """
    d = template.directions[None] * radii[:, None, :]
    if radial is not None:
        if np.any(radial <= 0):
            raise ValueError("deformed_ellipsoids: the radial factor must be positive")
        d = d * radial[:, :, None]
    verts = centers[:, None, :] + np.einsum("bij,bvj->bvi", rotations, d)
    return batch(verts, template.triangles)


# ----------------------------------------------------------------------------- measures


def triangle_areas(mesh: Mesh) -> np.ndarray:
    """[T] float64 triangle areas, square metres."""
    v = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def closed_volume(mesh: Mesh) -> float:
    """Volume of a closed, consistently wound mesh, cubic metres (sum of signed tetrahedra).

    Each triangle (a, b, c) and the origin span a tetrahedron of signed volume
    ``a . (b x c) / 6``; over a closed surface the signs cancel everywhere but inside.
    """
    v = mesh.vertices[mesh.triangles]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def closed_centroid(mesh: Mesh) -> np.ndarray:
    """[3] volumetric centroid of a closed mesh, metres (volume-weighted tetrahedron centroids)."""
    v = mesh.vertices[mesh.triangles]
    vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])) / 6.0
    total = vol.sum()
    if abs(total) < 1e-15:
        return mesh.vertices.mean(axis=0)
    return (vol[:, None] * v.sum(axis=1) / 4.0).sum(axis=0) / total


def sample_surface(mesh: Mesh, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points [count, 3] uniformly distributed over the surface (area-weighted).

    Triangles are drawn with probability proportional to their area, then a point is drawn
    uniformly inside each drawn triangle (square-root barycentric mapping).
    """
    areas = triangle_areas(mesh)
    idx = rng.choice(len(areas), size=count, p=areas / areas.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    w0, w1, w2 = 1.0 - s, s * (1.0 - r2), s * r2
    v = mesh.vertices[mesh.triangles[idx]]
    return w0[:, None] * v[:, 0] + w1[:, None] * v[:, 1] + w2[:, None] * v[:, 2]


# ----------------------------------------------------------------------------- object groups


@dataclass
class ObjectGroup:
    """Objects of one kind stored as one mesh: object ``i`` owns the next ``tri_counts[i]`` triangles.

    Attributes:
        kind: what the objects are (``fruit``, ``leaf``, ``stem``, ``pot``, ``soil``, ``ground``,
            ``wall``); the world maps kinds to semantic classes.
        mesh: all objects' triangles, consecutive per object.
        tri_counts: [n] int64 triangles per object.
        albedo: [n, 3] float32 base colour per object, in [0, 1].
        texture: relative per-triangle albedo variation (standard deviation).
        gloss: specular strength of the surface (0 = matte).
        smooth: shade with interpolated vertex normals instead of face normals.
        grain: amplitude of the fine per-pixel surface grain (soil, concrete, leaf tissue).
        cluster: [n] int64 fruit-cluster index within the plant (-1 where not a fruit), or None.
        label: [n] str sub-kind per object (``red_pepper``, ``lime`` ...), or None.
    """

    kind: str
    mesh: Mesh
    tri_counts: np.ndarray
    albedo: np.ndarray
    texture: float = 0.05
    gloss: float = 0.0
    smooth: bool = False
    grain: float = 0.0
    cluster: np.ndarray | None = None
    label: list[str] | None = None

    @property
    def num_objects(self) -> int:
        """Number of objects n."""
        return int(len(self.tri_counts))

    def object_meshes(self) -> list[Mesh]:
        """Each object's triangles as its own mesh (vertices shared, not copied)."""
        bounds = np.concatenate([[0], np.cumsum(self.tri_counts)])
        return [Mesh(self.mesh.vertices, self.mesh.triangles[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]

    def transformed(self, T: np.ndarray) -> ObjectGroup:
        """A copy moved by the rigid transform ``T`` [4, 4]."""
        return dataclasses.replace(self, mesh=self.mesh.transformed(T))
