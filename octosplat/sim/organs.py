"""What every crop plant is built from: tessellation levels, the grown plant, branch skeletons,
leaves, fruit shapes and their placement records. Shared by :mod:`octosplat.sim.pepper` and
:mod:`octosplat.sim.tomato`; plant frames are z up, metres, origin at the stem base.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from octosplat.sim import meshing as M
from octosplat.sim.meshing import Mesh, ObjectGroup

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
UP = np.array([0.0, 0.0, 1.0])

FRUIT_COLOURS: dict[str, tuple[float, float, float]] = {
    "red_pepper": (0.66, 0.05, 0.04),
    "yellow_pepper": (0.88, 0.66, 0.05),
    "orange_pepper": (0.88, 0.36, 0.04),
    "green_pepper": (0.14, 0.36, 0.07),
    "red_tomato": (0.76, 0.11, 0.06),
    "orange_tomato": (0.84, 0.33, 0.07),
    "lime": (0.34, 0.58, 0.12),
}
"""Base albedo of each fruit sub-kind (sRGB-like, in [0, 1])."""


@dataclass(frozen=True)
class Detail:
    """Tessellation of the plant meshes (a coarser one serves the rows beyond mapping range).

    Attributes:
        leaf_grid: vertex rows along and across a leaf blade.
        fruit_grid: meridians and latitude bands of a bell pepper's UV sphere.
        small_fruit_grid: the same for tomatoes and limes.
        tube_sides: vertices per stem ring.
        tube_points: points along a branch.
        twigs: mesh petioles and peduncles (invisible beyond a couple of metres).
    """

    leaf_grid: tuple[int, int] = (6, 4)
    fruit_grid: tuple[int, int] = (24, 14)
    small_fruit_grid: tuple[int, int] = (16, 10)
    tube_sides: int = 5
    tube_points: int = 8
    twigs: bool = True


FULL_DETAIL = Detail()
LOW_DETAIL = Detail(
    leaf_grid=(3, 2), fruit_grid=(8, 5), small_fruit_grid=(6, 4), tube_sides=3, tube_points=3, twigs=False
)


@dataclass
class Plant:
    """One grown plant in its own frame (origin at the stem base, z up, metres).

    Attributes:
        variant: variant name.
        groups: stem system (one object), leaves, and one group per fruit shape.
        height: highest vertex above the stem base, metres.
    """

    variant: str
    groups: list[ObjectGroup]
    height: float = 0.0

    def transformed(self, T: np.ndarray) -> Plant:
        """The plant moved by the rigid transform ``T`` [4, 4]."""
        return Plant(self.variant, [g.transformed(T) for g in self.groups], self.height)

    @property
    def num_triangles(self) -> int:
        """Triangles over all groups."""
        return sum(g.mesh.num_triangles for g in self.groups)


# ----------------------------------------------------------------------------- growth steps


@dataclass
class Skeleton:
    """Branch polylines and the organs that hang off them, collected while growing."""

    paths: list[np.ndarray] = field(default_factory=list)  # [N, 3] each
    radii: list[np.ndarray] = field(default_factory=list)  # [N] each
    twigs: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list)  # a, b, radius
    leaf_sites: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list)  # p, dir, scale
    fork_nodes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # p, parent dir

    def stem_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Points [P, 3] along every branch and twig with their radius [P], for collision tests."""
        pts, rad = [], []
        for p, r in zip(self.paths, self.radii):
            t = np.linspace(0.0, 1.0, 4 * len(p))
            idx = np.minimum((t * (len(p) - 1)).astype(int), len(p) - 2)
            f = t * (len(p) - 1) - idx
            pts.append(p[idx] * (1 - f)[:, None] + p[idx + 1] * f[:, None])
            rad.append(r[idx] * (1 - f) + r[idx + 1] * f)
        for a, b, r in self.twigs:
            t = np.linspace(0.0, 1.0, 6)[:, None]
            pts.append(a * (1 - t) + b * t)
            rad.append(np.full(6, r))
        return np.concatenate(pts), np.concatenate(rad)


def unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, np.float64)
    if v.ndim == 1:  # the common case in the growth loops: skip numpy's general machinery
        return v / np.sqrt(v @ v)
    return v / np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~20 us of overhead per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def wander_path(
    start: np.ndarray,
    direction: np.ndarray,
    length: float,
    n: int,
    wander: float,
    lift: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """A gently bending polyline [n, 3]: random turns plus a pull towards +z (gravitropism)."""
    pts = [start]
    d = unit(direction)
    step = length / (n - 1)
    for _ in range(n - 1):
        d = unit(d + wander * rng.normal(size=3) + lift * UP)
        pts.append(pts[-1] + step * d)
    return np.array(pts)


def pick(kinds: tuple[tuple[str, float], ...], rng: np.random.Generator) -> str:
    names, w = zip(*kinds)
    w = np.asarray(w, np.float64)
    return str(names[rng.choice(len(names), p=w / w.sum())])


def jitter(colour: tuple[float, float, float], amount: float, rng: np.random.Generator) -> np.ndarray:
    """A colour varied per object: overall brightness and a little hue noise."""
    c = np.asarray(colour) * (1.0 + amount * rng.normal()) + 0.3 * amount * rng.normal(size=3) * np.asarray(
        colour
    )
    return np.clip(c, 0.0, 1.0).astype(np.float32)


# ----------------------------------------------------------------------------- leaves


def leaves_at(
    sites: list[tuple[np.ndarray, np.ndarray, float]],
    length: tuple[float, float],
    colour,
    detail: Detail,
    rng: np.random.Generator,
    petiole: tuple[float, float] = (0.02, 0.04),
) -> tuple[Mesh, list[tuple[np.ndarray, np.ndarray, float]], np.ndarray]:
    """Simple leaves with petioles at ``sites`` (point, outward direction, size scale).

    Returns the blade mesh (one object per leaf, equal triangle counts), the petiole twigs and the
    per-leaf albedo [L, 3].
    """
    n = len(sites)
    p = np.array([s[0] for s in sites])
    out = unit(np.array([s[1] for s in sites]))
    scale = np.array([s[2] for s in sites])
    plen = rng.uniform(*petiole, n) * scale
    base = p + plen[:, None] * out
    elev = rng.uniform(-0.15, 0.5, n)
    horiz = out - np.sum(out * UP, axis=1, keepdims=True) * UP
    horiz = unit(horiz + 1e-6 * rng.normal(size=(n, 3)))
    u = unit(horiz * np.cos(elev)[:, None] + UP * np.sin(elev)[:, None])
    normal = unit(UP - np.sum(UP * u, axis=1, keepdims=True) * u + 0.25 * rng.normal(size=(n, 3)))
    normal = unit(normal - np.sum(normal * u, axis=1, keepdims=True) * u)
    across = np.cross(normal, u)
    frames = np.stack([u, across, normal], axis=2)
    L = rng.uniform(*length, n) * scale
    mesh = M.leaf_blades(
        frames,
        base,
        L,
        L * rng.uniform(0.42, 0.55, n),
        rng.uniform(0.2, 0.9, n),
        rng.uniform(0.1, 0.4, n),
        rng.uniform(-0.4, 0.4, n),
        *detail.leaf_grid,
    )
    twigs = [(p[i], base[i], 0.0025) for i in range(n)]
    albedo = np.stack([jitter(colour, 0.08, rng) for _ in range(n)])
    return mesh, twigs, albedo


def leaves_inside(verts: np.ndarray, hulls: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """[n] bool: leaves (vertices [n, V, 3]) with a vertex inside a fruit hull (centre, R, semi-axes)."""
    bad = np.zeros(len(verts), bool)
    for centre, R, radii in hulls:
        local = (verts - centre) @ R / radii
        bad |= (np.sum(local**2, axis=2) < 1.0).any(axis=1)
    return bad


def drop_leaves_inside(
    mesh: Mesh, albedo: np.ndarray, fruits: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
) -> tuple[Mesh, np.ndarray]:
    """Remove leaves any vertex of which lies inside one of the fruit hulls (centre, R, semi-axes)."""
    n = len(albedo)
    if n == 0 or not fruits:
        return mesh, albedo
    verts = mesh.vertices.reshape(n, -1, 3)
    bad = leaves_inside(verts, fruits)
    keep = ~bad
    per_v, per_t = verts.shape[1], len(mesh.triangles) // n
    tris = mesh.triangles.reshape(n, per_t, 3)[keep] - (np.arange(n)[keep] * per_v)[:, None, None]
    kept = M.batch(verts[keep], tris[0] if keep.any() else np.zeros((0, 3), np.int64))
    return kept, albedo[keep]


# ----------------------------------------------------------------------------- fruits


def pepper_radial(t: M.SphereTemplate, n: int, rng: np.random.Generator) -> np.ndarray:
    """[n, V] radial factors of blocky, lobed bell peppers (template +z is the stem end)."""
    th, ph = t.theta[None], t.phi[None]
    lobes = rng.choice([3, 4], size=(n, 1), p=[0.4, 0.6])
    phase = rng.uniform(0, 2 * np.pi, (n, 1))
    amp = rng.uniform(0.05, 0.10, (n, 1))
    m = 2.6  # superellipse exponent of the profile: boxier than an ellipse
    box = (np.abs(np.cos(th)) ** m + np.abs(np.sin(th)) ** m) ** (-1.0 / m)
    r = box * (1.0 + amp * np.cos(lobes * (ph + phase)) * np.sin(th) ** 2)
    r *= 1.0 + rng.uniform(0.04, 0.12, (n, 1)) * np.cos(th)  # shoulders wider than the blossom end
    r *= 1.0 - rng.uniform(0.15, 0.25, (n, 1)) * np.exp(-((th / 0.42) ** 2))  # stem cavity
    r *= 1.0 - rng.uniform(0.05, 0.12, (n, 1)) * np.exp(-(((np.pi - th) / 0.45) ** 2))  # blossom end
    bump_phase = rng.uniform(0, 2 * np.pi, (n, 1))
    r *= 1.0 + 0.03 * np.sin(2 * ph + bump_phase) * np.sin(th)  # asymmetry
    return r


def round_radial(t: M.SphereTemplate, n: int, ribs: float, rng: np.random.Generator) -> np.ndarray:
    """[n, V] radial factors of round fruits (tomato, lime) with shallow ribs and a stem dimple."""
    th, ph = t.theta[None], t.phi[None]
    phase = rng.uniform(0, 2 * np.pi, (n, 1))
    k = rng.choice([5, 6], size=(n, 1))
    r = 1.0 + ribs * np.cos(k * (ph + phase)) * np.sin(th) ** 4
    r *= 1.0 - rng.uniform(0.08, 0.15, (n, 1)) * np.exp(-((th / 0.35) ** 2))
    return r


@dataclass
class PlacedFruit:
    """A fruit decided but not yet meshed: pose, semi-axes and its radial deformation.

    Attributes:
        centre: [3] body origin, metres.
        R: [3, 3] body-to-plant rotation (body +z is the stem end).
        radii: [3] semi-axes of the undeformed ellipsoid, metres.
        radial: [V] radial factor per template vertex.
        extents: [3] largest |coordinate| of the deformed surface along each body axis, metres.
        bound: radius of the bounding sphere about ``centre``, metres.
    """

    centre: np.ndarray
    R: np.ndarray
    radii: np.ndarray
    radial: np.ndarray
    extents: np.ndarray
    bound: float

    @classmethod
    def make(cls, t: M.SphereTemplate, centre, R, radii, radial) -> PlacedFruit:
        local = t.directions * radii * radial[:, None]
        return cls(
            centre, R, radii, radial, np.abs(local).max(axis=0), float(np.linalg.norm(local, axis=1).max())
        )

    def hull(self, pad: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centre, R, semi-axes) of an ellipsoid enclosing the deformed surface, grown by ``pad`` m
        (the 1.1 covers the corners of the blocky profile)."""
        return self.centre, self.R, self.extents * 1.1 + pad

    def clear_of(self, others: list[PlacedFruit], gap: float) -> bool:
        """Whether the bounding spheres stay ``gap`` m apart from every one of ``others``."""
        return all(np.linalg.norm(self.centre - o.centre) >= self.bound + o.bound + gap for o in others)


def make_fruit_group(
    fruits: list[PlacedFruit],
    labels: list[str],
    clusters: list[int],
    t: M.SphereTemplate,
    rng: np.random.Generator,
    gloss: float,
) -> ObjectGroup | None:
    if not fruits:
        return None
    n = len(fruits)
    mesh = M.deformed_ellipsoids(
        t,
        np.array([f.centre for f in fruits]),
        np.array([f.R for f in fruits]),
        np.array([f.radii for f in fruits]),
        np.array([f.radial for f in fruits]),
    )
    albedo = np.stack([jitter(FRUIT_COLOURS[lab], 0.06, rng) for lab in labels])
    return ObjectGroup(
        kind="fruit",
        mesh=mesh,
        tri_counts=np.full(n, len(t.triangles), np.int64),
        albedo=albedo,
        texture=0.03,
        gloss=gloss,
        smooth=True,
        grain=0.03,
        cluster=np.asarray(clusters, np.int64),
        label=list(labels),
    )


def stem_group(sk: Skeleton, colour, detail: Detail, rng: np.random.Generator) -> ObjectGroup:
    parts = []
    for n in sorted({len(p) for p in sk.paths}):  # one batch per point count
        group = [(p, r) for p, r in zip(sk.paths, sk.radii) if len(p) == n]
        parts.append(
            M.tubes(np.array([g[0] for g in group]), np.array([g[1] for g in group]), detail.tube_sides)
        )
    if sk.twigs and detail.twigs:
        a = np.array([t[0] for t in sk.twigs])
        b = np.array([t[1] for t in sk.twigs])
        r = np.array([t[2] for t in sk.twigs])
        parts.append(M.tubes(np.stack([a, b], 1), np.stack([r, r], 1), max(3, detail.tube_sides - 2)))
    mesh = M.concat(parts)
    return ObjectGroup(
        kind="stem",
        mesh=mesh,
        tri_counts=np.array([mesh.num_triangles]),
        albedo=jitter(colour, 0.05, rng)[None],
        texture=0.06,
        grain=0.10,
    )


def finish(variant: str, groups: list[ObjectGroup | None]) -> Plant:
    groups = [g for g in groups if g is not None and g.mesh.num_triangles]
    height = max(float(g.mesh.vertices[:, 2].max()) for g in groups)
    return Plant(variant, groups, height)
