"""Procedural crop plants as triangle meshes: two bell-pepper variants, a tomato and a lab plant.

A plant is grown in its own frame (origin at the stem base on the soil, z up, metres) from a
random generator, so that the same generator state always gives the same plant. Stems, leaves
and fruits come back as :class:`~octosplat.sim.meshing.ObjectGroup` s; semantics are the world's
business. Fruits are closed, non-overlapping surfaces (their volume is exact).
"""

from __future__ import annotations

import dataclasses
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


@dataclass(frozen=True)
class PepperVariant:
    """Morphology of a bell-pepper variant; ranges are drawn per plant.

    Attributes:
        name: variant name.
        height: plant height above the soil, metres.
        first_fork: height of the first fork as a fraction of the plant height.
        first_arity: branches at the first fork (later forks have two).
        levels: forking levels after the first fork.
        leaf_spacing: arc length between leaves along a branch, metres.
        leaf_length: leaf blade length, metres.
        fruit_probability: chance of a fruit at each fork.
        fruit_length: fruit length along its axis, metres.
        fruit_width: fruit diameter, metres.
        fruit_kinds: fruit sub-kinds and their weights.
        leaf_colour: base leaf albedo.
        stem_colour: base stem albedo.
    """

    name: str
    height: tuple[float, float]
    first_fork: tuple[float, float]
    first_arity: int
    levels: int
    leaf_spacing: float
    leaf_length: tuple[float, float]
    fruit_probability: float
    fruit_length: tuple[float, float]
    fruit_width: tuple[float, float]
    fruit_kinds: tuple[tuple[str, float], ...]
    leaf_colour: tuple[float, float, float] = (0.15, 0.34, 0.09)
    stem_colour: tuple[float, float, float] = (0.27, 0.43, 0.17)


PEPPER_COMPACT = PepperVariant(
    name="pepper_compact",
    height=(0.70, 0.85),
    first_fork=(0.22, 0.30),
    first_arity=2,
    levels=3,
    leaf_spacing=0.032,
    leaf_length=(0.10, 0.15),
    fruit_probability=0.8,
    fruit_length=(0.07, 0.09),
    fruit_width=(0.065, 0.08),
    fruit_kinds=(("red_pepper", 0.8), ("orange_pepper", 0.2)),
)
"""Bell pepper A: compact plant, two main branches, medium leaf density, few large red fruits."""

PEPPER_TALL = PepperVariant(
    name="pepper_tall",
    height=(0.90, 1.10),
    first_fork=(0.18, 0.25),
    first_arity=3,
    levels=3,
    leaf_spacing=0.03,
    leaf_length=(0.11, 0.17),
    fruit_probability=0.75,
    fruit_length=(0.075, 0.10),
    fruit_width=(0.065, 0.085),
    fruit_kinds=(("yellow_pepper", 0.6), ("red_pepper", 0.4)),
    leaf_colour=(0.13, 0.31, 0.08),
)
"""Bell pepper B: tall dense plant, three main branches, many leaves, fruits inside the canopy."""


@dataclass(frozen=True)
class TomatoVariant:
    """Morphology of a truss tomato; ranges are drawn per plant.

    Attributes:
        name: variant name.
        height: plant height above the soil, metres.
        internode: stem length between leaves, metres.
        leaflets: leaflets per compound leaf (odd: pairs plus a terminal one).
        rachis_length: compound-leaf length, metres.
        trusses: number of fruit clusters.
        truss_size: fruits per cluster.
        fruit_radius: fruit equatorial radius, metres.
        fruit_kinds: fruit sub-kinds and their weights.
    """

    name: str = "tomato"
    height: tuple[float, float] = (1.0, 1.25)
    internode: tuple[float, float] = (0.06, 0.08)
    leaflets: int = 9
    rachis_length: tuple[float, float] = (0.26, 0.38)
    trusses: tuple[int, int] = (3, 5)
    truss_size: tuple[int, int] = (4, 7)
    fruit_radius: tuple[float, float] = (0.021, 0.028)
    fruit_kinds: tuple[tuple[str, float], ...] = (("red_tomato", 0.75), ("orange_tomato", 0.25))
    leaf_colour: tuple[float, float, float] = (0.20, 0.40, 0.13)
    stem_colour: tuple[float, float, float] = (0.33, 0.48, 0.21)


TOMATO = TomatoVariant()
"""Truss tomato: single stem, compound leaves, fruits in tight touching clusters."""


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


# ----------------------------------------------------------------------------- growth helpers


@dataclass
class _Skeleton:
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


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, np.float64)
    if v.ndim == 1:  # the common case in the growth loops: skip numpy's general machinery
        return v / np.sqrt(v @ v)
    return v / np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~20 us of overhead per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _wander_path(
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
    d = _unit(direction)
    step = length / (n - 1)
    for _ in range(n - 1):
        d = _unit(d + wander * rng.normal(size=3) + lift * UP)
        pts.append(pts[-1] + step * d)
    return np.array(pts)


def _pick(kinds: tuple[tuple[str, float], ...], rng: np.random.Generator) -> str:
    names, w = zip(*kinds)
    w = np.asarray(w, np.float64)
    return str(names[rng.choice(len(names), p=w / w.sum())])


def _jitter(colour: tuple[float, float, float], amount: float, rng: np.random.Generator) -> np.ndarray:
    """A colour varied per object: overall brightness and a little hue noise."""
    c = np.asarray(colour) * (1.0 + amount * rng.normal()) + 0.3 * amount * rng.normal(size=3) * np.asarray(
        colour
    )
    return np.clip(c, 0.0, 1.0).astype(np.float32)


# ----------------------------------------------------------------------------- leaves


def _leaves_at(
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
    out = _unit(np.array([s[1] for s in sites]))
    scale = np.array([s[2] for s in sites])
    plen = rng.uniform(*petiole, n) * scale
    base = p + plen[:, None] * out
    elev = rng.uniform(-0.15, 0.5, n)
    horiz = out - np.sum(out * UP, axis=1, keepdims=True) * UP
    horiz = _unit(horiz + 1e-6 * rng.normal(size=(n, 3)))
    u = _unit(horiz * np.cos(elev)[:, None] + UP * np.sin(elev)[:, None])
    normal = _unit(UP - np.sum(UP * u, axis=1, keepdims=True) * u + 0.25 * rng.normal(size=(n, 3)))
    normal = _unit(normal - np.sum(normal * u, axis=1, keepdims=True) * u)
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
    albedo = np.stack([_jitter(colour, 0.08, rng) for _ in range(n)])
    return mesh, twigs, albedo


def _leaves_inside(verts: np.ndarray, hulls: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """[n] bool: leaves (vertices [n, V, 3]) with a vertex inside a fruit hull (centre, R, semi-axes)."""
    bad = np.zeros(len(verts), bool)
    for centre, R, radii in hulls:
        local = (verts - centre) @ R / radii
        bad |= (np.sum(local**2, axis=2) < 1.0).any(axis=1)
    return bad


def _drop_leaves_inside(
    mesh: Mesh, albedo: np.ndarray, fruits: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
) -> tuple[Mesh, np.ndarray]:
    """Remove leaves any vertex of which lies inside one of the fruit hulls (centre, R, semi-axes)."""
    n = len(albedo)
    if n == 0 or not fruits:
        return mesh, albedo
    verts = mesh.vertices.reshape(n, -1, 3)
    bad = _leaves_inside(verts, fruits)
    keep = ~bad
    per_v, per_t = verts.shape[1], len(mesh.triangles) // n
    tris = mesh.triangles.reshape(n, per_t, 3)[keep] - (np.arange(n)[keep] * per_v)[:, None, None]
    kept = M.batch(verts[keep], tris[0] if keep.any() else np.zeros((0, 3), np.int64))
    return kept, albedo[keep]


# ----------------------------------------------------------------------------- fruits


def _pepper_radial(t: M.SphereTemplate, n: int, rng: np.random.Generator) -> np.ndarray:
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


def _round_radial(t: M.SphereTemplate, n: int, ribs: float, rng: np.random.Generator) -> np.ndarray:
    """[n, V] radial factors of round fruits (tomato, lime) with shallow ribs and a stem dimple."""
    th, ph = t.theta[None], t.phi[None]
    phase = rng.uniform(0, 2 * np.pi, (n, 1))
    k = rng.choice([5, 6], size=(n, 1))
    r = 1.0 + ribs * np.cos(k * (ph + phase)) * np.sin(th) ** 4
    r *= 1.0 - rng.uniform(0.08, 0.15, (n, 1)) * np.exp(-((th / 0.35) ** 2))
    return r


@dataclass
class _PlacedFruit:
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
    def make(cls, t: M.SphereTemplate, centre, R, radii, radial) -> _PlacedFruit:
        local = t.directions * radii * radial[:, None]
        return cls(
            centre, R, radii, radial, np.abs(local).max(axis=0), float(np.linalg.norm(local, axis=1).max())
        )

    def hull(self, pad: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centre, R, semi-axes) of an ellipsoid enclosing the deformed surface, grown by ``pad`` m
        (the 1.1 covers the corners of the blocky profile)."""
        return self.centre, self.R, self.extents * 1.1 + pad

    def clear_of(self, others: list[_PlacedFruit], gap: float) -> bool:
        """Whether the bounding spheres stay ``gap`` m apart from every one of ``others``."""
        return all(np.linalg.norm(self.centre - o.centre) >= self.bound + o.bound + gap for o in others)


def _fruit_group(
    fruits: list[_PlacedFruit],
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
    albedo = np.stack([_jitter(FRUIT_COLOURS[lab], 0.06, rng) for lab in labels])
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


def _stem_group(sk: _Skeleton, colour, detail: Detail, rng: np.random.Generator) -> ObjectGroup:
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
        albedo=_jitter(colour, 0.05, rng)[None],
        texture=0.06,
        grain=0.10,
    )


def _finish(variant: str, groups: list[ObjectGroup | None]) -> Plant:
    groups = [g for g in groups if g is not None and g.mesh.num_triangles]
    height = max(float(g.mesh.vertices[:, 2].max()) for g in groups)
    return Plant(variant, groups, height)


# ----------------------------------------------------------------------------- pepper


def _grow_branch(
    sk: _Skeleton,
    start,
    direction,
    length,
    radius,
    level,
    v: PepperVariant,
    detail: Detail,
    rng,
    arity: int,
) -> None:
    path = _wander_path(start, direction, length, detail.tube_points, 0.12, 0.10, rng)
    sk.paths.append(path)
    sk.radii.append(np.linspace(radius, radius * 0.75, len(path)))
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    n_leaves = max(1, int(arc[-1] / v.leaf_spacing))
    az0 = rng.uniform(0, 2 * np.pi)
    tangent = _unit(path[-1] - path[0])
    frame = M.orthonormal_frame(tangent[None])[0]
    for i in range(n_leaves):
        s = (i + rng.uniform(0.3, 0.7)) / n_leaves * arc[-1]
        p = np.array([np.interp(s, arc, path[:, k]) for k in range(3)])
        az = az0 + i * GOLDEN_ANGLE
        out = np.cos(az) * frame[:, 0] + np.sin(az) * frame[:, 1] + 0.3 * tangent
        sk.leaf_sites.append((p, out, 1.0))
    end = path[-1]
    if level >= v.levels:
        for _ in range(rng.integers(2, 4)):  # young leaves at the shoot tip
            az = rng.uniform(0, 2 * np.pi)
            sk.leaf_sites.append((end, np.array([np.cos(az), np.sin(az), 0.8]), 0.6))
        return
    sk.fork_nodes.append((end, tangent))
    spread = rng.uniform(0.35, 0.6)
    az = rng.uniform(0, 2 * np.pi)
    for k in range(arity):
        a = az + 2 * np.pi * k / arity
        d = tangent * np.cos(spread) + np.sin(spread) * (np.cos(a) * frame[:, 0] + np.sin(a) * frame[:, 1])
        _grow_branch(sk, end, d, length * rng.uniform(0.7, 0.85), radius * 0.72, level + 1, v, detail, rng, 2)


def _place_pepper_fruits(sk: _Skeleton, v: PepperVariant, t: M.SphereTemplate, rng: np.random.Generator):
    """Pendant fruits at the forks, each beside its fork, clear of stems and of one another."""
    stem_pts, stem_r = sk.stem_points()
    placed: list[_PlacedFruit] = []
    labels: list[str] = []
    for node, _ in sk.fork_nodes:
        if rng.random() > v.fruit_probability:
            continue
        length, width = rng.uniform(*v.fruit_length), rng.uniform(*v.fruit_width)
        radii = np.array([width / 2, width / 2 * rng.uniform(0.9, 1.0), length / 2])
        radial = _pepper_radial(t, 1, rng)[0]
        for _ in range(8):
            az = rng.uniform(0, 2 * np.pi)
            out = np.array([np.cos(az), np.sin(az), 0.0])
            tilt = rng.uniform(0.0, 0.35)
            axis = _unit(UP * np.cos(tilt) + out * np.sin(tilt))  # stem end up, leaning outwards
            R = M.axis_angle(_cross(UP, axis) + 1e-9, [np.arccos(np.clip(axis @ UP, -1, 1))])[0]
            R = R @ M.rotation_z(rng.uniform(0, 2 * np.pi))
            probe = _PlacedFruit.make(t, np.zeros(3), R, radii, radial)
            offset = probe.extents[:2].max() + 0.012
            drop = rng.uniform(0.015, 0.03)
            fruit = _PlacedFruit.make(
                t, node + out * offset - UP * (drop + probe.extents[2]), R, radii, radial
            )
            c, Rf, semi = fruit.hull(0.004)
            local = (stem_pts - c) @ Rf / (semi + stem_r[:, None])
            if np.any(np.sum(local**2, axis=1) < 1.0) or fruit.centre[2] - fruit.bound < 0.06:
                continue
            if not fruit.clear_of(placed, 0.004):
                continue
            placed.append(fruit)
            labels.append(_pick(v.fruit_kinds, rng))
            top = fruit.centre + R[:, 2] * fruit.extents[2] * 0.85
            bend = node + out * offset * 0.6 - UP * 0.005
            sk.twigs.append((node, bend, 0.0045))
            sk.twigs.append((bend, top, 0.005))
            break
    return placed, labels


def grow_pepper(
    v: PepperVariant,
    rng: np.random.Generator,
    detail: Detail = FULL_DETAIL,
    fruit_kinds: tuple[tuple[str, float], ...] | None = None,
) -> Plant:
    """A bell-pepper plant: dichotomous branching, ovate leaves, blocky pendant fruits at the forks.

    Args:
        v: the variant's morphology.
        rng: the generator every random choice is drawn from.
        detail: tessellation.
        fruit_kinds: overrides ``v.fruit_kinds`` (e.g. green, red and yellow peppers).
    """
    if fruit_kinds is not None:
        v = PepperVariant(**{**v.__dict__, "fruit_kinds": fruit_kinds})
    height = rng.uniform(*v.height)
    sk = _Skeleton()
    trunk = height * rng.uniform(*v.first_fork)
    rest = height - trunk
    level_len = rest / sum(0.78**k for k in range(v.levels + 1)) * 1.15
    lean = rng.normal(scale=0.08, size=3)
    path = _wander_path(np.zeros(3), UP + lean * [1, 1, 0], trunk, detail.tube_points, 0.04, 0.1, rng)
    sk.paths.append(path)
    sk.radii.append(np.linspace(0.011, 0.009, len(path)))
    for i in range(1, 5):  # leaves on the trunk
        p = path[int((len(path) - 1) * i / 5)]
        az = rng.uniform(0, 2 * np.pi)
        sk.leaf_sites.append((p, np.array([np.cos(az), np.sin(az), 0.3]), 0.9))
    tangent = _unit(path[-1] - path[-2])
    frame = M.orthonormal_frame(tangent[None])[0]
    sk.fork_nodes.append((path[-1], tangent))
    az = rng.uniform(0, 2 * np.pi)
    for k in range(v.first_arity):
        a = az + 2 * np.pi * k / v.first_arity + rng.normal(scale=0.2)
        spread = rng.uniform(0.35, 0.55)
        d = tangent * np.cos(spread) + np.sin(spread) * (np.cos(a) * frame[:, 0] + np.sin(a) * frame[:, 1])
        _grow_branch(sk, path[-1], d, level_len, 0.0075, 1, v, detail, rng, 2)
    template = M.sphere_template(*detail.fruit_grid)
    fruits, labels = _place_pepper_fruits(sk, v, template, rng)
    leaves, twigs, albedo = _leaves_at(sk.leaf_sites, v.leaf_length, v.leaf_colour, detail, rng)
    sk.twigs.extend(twigs)
    leaves, albedo = _drop_leaves_inside(leaves, albedo, [f.hull(0.005) for f in fruits])
    per_leaf = (detail.leaf_grid[0] - 1) * (detail.leaf_grid[1] - 1) * 2
    leaf_group = ObjectGroup(
        "leaf", leaves, np.full(len(albedo), per_leaf, np.int64), albedo, texture=0.08, grain=0.12
    )
    fruit_group = _fruit_group(fruits, labels, list(range(len(fruits))), template, rng, gloss=0.5)
    return _finish(v.name, [_stem_group(sk, v.stem_colour, detail, rng), leaf_group, fruit_group])


# ----------------------------------------------------------------------------- tomato


def _pack_truss(
    anchor: np.ndarray,
    direction: np.ndarray,
    radii: np.ndarray,
    rng: np.random.Generator,
    gap: float = 0.0008,
) -> np.ndarray:
    """Centres [n, 3] of ``n`` touching, non-overlapping spheres hung along a truss.

    Spheres start along the truss axis with a zig-zag and are relaxed: overlapping pairs are
    pushed apart, every sphere is pulled towards its neighbour chain so that they touch, and a
    final pass removes any remaining overlap.
    """
    n = len(radii)
    d = _unit(direction)
    side = _unit(_cross(d, UP) + 1e-6)
    pos = np.array(
        [
            anchor + d * (radii[0] + i * 1.3 * radii.mean()) + side * ((-1) ** i) * 0.6 * radii[i]
            for i in range(n)
        ]
    )
    pos += rng.normal(scale=0.003, size=pos.shape)
    need = radii[:, None] + radii[None, :] + gap
    chain = need[np.arange(1, n), np.arange(n - 1)]
    eye = np.eye(n)
    for _ in range(120):
        diff = pos[:, None] - pos[None]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)) + eye
        push = np.maximum(need - dist, 0.0) * (1.0 - eye)
        step = 0.5 * np.einsum("ij,ijk->ik", push / dist, diff)
        # cohesion: each fruit drifts towards its predecessor on the truss (keeps the cluster tight)
        v = pos[:-1] - pos[1:]
        dv = np.maximum(np.sqrt(np.einsum("ij,ij->i", v, v)), 1e-9)
        step[1:] += (0.3 * np.maximum(dv - chain, 0.0) / dv)[:, None] * v
        pos += step
        if np.abs(step).max() < 2e-5:  # settled
            break
    for _ in range(50):  # hard separation
        diff = pos[:, None] - pos[None]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)) + eye * 1e3
        over = need - dist
        if over.max() <= 0:
            break
        pos += 0.55 * np.einsum("ij,ijk->ik", np.maximum(over, 0.0) / dist, diff)
    return pos


def _truss_fruits(
    anchor: np.ndarray,
    direction: np.ndarray,
    radii: np.ndarray,
    radial: np.ndarray,
    t: M.SphereTemplate,
    obstacles: np.ndarray,
    clearance: np.ndarray,
    rng: np.random.Generator,
) -> list[_PlacedFruit]:
    """One truss of touching fruits clear of ``obstacles`` [P, 3] (each with its ``clearance``).

    Fruits that would cut an obstacle are dropped and the rest packed again (three rounds), and
    only the fruits connected to the truss's first fruit by touching chains are kept.
    """
    keep = np.arange(len(radii))
    placed: list[_PlacedFruit] = []
    for _ in range(3):
        bound = radii[keep] * radial[keep].max(axis=1)  # the ribs reach beyond the equatorial radius
        centres = _pack_truss(anchor, direction, bound, rng)
        placed, ok = [], []
        for c, i in zip(centres, keep):
            r = radii[i]
            ax = np.array([r, r, r * rng.uniform(0.8, 0.9)])
            R = (
                M.rotation_z(rng.uniform(0, 2 * np.pi))
                @ M.axis_angle(rng.normal(size=3) + 1e-9, [rng.uniform(0, 0.3)])[0]
            )
            fruit = _PlacedFruit.make(t, c, R, ax, radial[i])
            near = np.sum((obstacles - c) ** 2, axis=1) < (fruit.bound + clearance + 0.002) ** 2
            ok.append(not near.any() and c[2] - fruit.bound >= 0.05)
            placed.append(fruit)
        if all(ok) or not any(ok):
            break
        keep = keep[np.array(ok)]
    placed = [f for f, good in zip(placed, ok) if good]
    if not placed:
        return []
    connected, frontier = {0}, [0]
    while frontier:  # fruits reachable from the first one through gaps under 3 mm
        i = frontier.pop()
        for j in range(len(placed)):
            if j not in connected and np.linalg.norm(placed[i].centre - placed[j].centre) < (
                placed[i].bound + placed[j].bound + 0.003
            ):
                connected.add(j)
                frontier.append(j)
    return [placed[i] for i in sorted(connected)]


def grow_tomato(v: TomatoVariant, rng: np.random.Generator, detail: Detail = FULL_DETAIL) -> Plant:
    """A truss tomato: single stem, compound leaves of ``v.leaflets`` leaflets, touching clusters."""
    height = rng.uniform(*v.height)
    sk = _Skeleton()
    n_pts = max(detail.tube_points * 2, 6)
    path = _wander_path(
        np.zeros(3), UP + rng.normal(scale=0.05, size=3) * [1, 1, 0], height, n_pts, 0.05, 0.2, rng
    )
    sk.paths.append(path)
    sk.radii.append(np.linspace(0.012, 0.006, n_pts))
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    nodes = []
    s = 0.12
    while s < arc[-1] - 0.04:
        nodes.append(s)
        s += rng.uniform(*v.internode)
    leaflet_sites = []  # (frame, origin, length, width)
    az0 = rng.uniform(0, 2 * np.pi)
    n_trusses = int(rng.integers(v.trusses[0], v.trusses[1] + 1))
    truss_nodes = set(np.linspace(2, max(3, len(nodes) - 2), n_trusses).astype(int).tolist())
    truss_specs = []
    for i, s in enumerate(nodes):
        p = np.array([np.interp(s, arc, path[:, k]) for k in range(3)])
        az = az0 + i * GOLDEN_ANGLE
        out = np.array([np.cos(az), np.sin(az), 0.0])
        young = 1.0 - 0.45 * max(0.0, (s / arc[-1] - 0.7) / 0.3)
        L = rng.uniform(*v.rachis_length) * young
        rise = rng.uniform(0.25, 0.6)
        rachis = _wander_path(p, out * np.cos(rise) + UP * np.sin(rise), L, 5, 0.05, -0.18, rng)
        sk.paths.append(rachis)
        sk.radii.append(np.linspace(0.004, 0.002, len(rachis)))
        pairs = (v.leaflets - 1) // 2
        for j in range(pairs + 1):
            frac = 0.35 + 0.65 * j / max(pairs, 1)
            k = min(int(frac * (len(rachis) - 1)), len(rachis) - 2)
            q, tan = rachis[k], _unit(rachis[k + 1] - rachis[k])
            lat = _unit(_cross(tan, UP) + 1e-6)
            size = (0.065 + 0.035 * frac) * young
            dirs = [tan] if j == pairs else [_unit(lat + 0.3 * tan), _unit(-lat + 0.3 * tan)]
            for d in dirs:
                d = _unit(d + rng.normal(scale=0.12, size=3) + [0, 0, rng.uniform(-0.1, 0.2)])
                nrm = _unit(UP - (UP @ d) * d + rng.normal(scale=0.2, size=3))
                nrm = _unit(nrm - (nrm @ d) * d)
                leaflet_sites.append(
                    (np.stack([d, _cross(nrm, d), nrm], 1), q, size * rng.uniform(0.85, 1.15))
                )
        if i in truss_nodes:
            truss_specs.append((p, -out, len(truss_specs)))
    frames = np.array([s[0] for s in leaflet_sites])
    origins = np.array([s[1] for s in leaflet_sites])
    size = np.array([s[2] for s in leaflet_sites])
    nl = len(size)
    blades = M.leaf_blades(
        frames,
        origins,
        size,
        size * rng.uniform(0.45, 0.6, nl),
        rng.uniform(0.2, 0.7, nl),
        rng.uniform(0.05, 0.3, nl),
        rng.uniform(-0.3, 0.3, nl),
        *detail.leaf_grid,
        taper=(0.5, 0.9),
    )
    # trusses emerge between leaves on the other side and hang outwards and down; a fruit that
    # would cut a stem is left out, a leaflet that would cut a fruit is folded away (collapsed
    # to its base point, so that every compound leaf keeps its triangle count)
    template = M.sphere_template(*detail.small_fruit_grid)
    fruits: list[_PlacedFruit] = []
    labels, clusters = [], []
    obstacles, clearance = sk.stem_points()
    for p, out, cid in truss_specs:
        n = int(rng.integers(v.truss_size[0], v.truss_size[1] + 1))
        radii = rng.uniform(*v.fruit_radius, n)
        radial = _round_radial(template, n, 0.03, rng)
        ped_end = p + out * rng.uniform(0.05, 0.08) - UP * 0.03
        sk.twigs.append((p, ped_end, 0.003))
        kind = _pick(v.fruit_kinds, rng)
        truss = _truss_fruits(
            ped_end, out * 0.8 - UP * 0.6, radii, radial, template, obstacles, clearance, rng
        )
        for fruit in truss:
            fruits.append(fruit)
            labels.append(kind)
            clusters.append(cid)
            sk.twigs.append((ped_end, fruit.centre + fruit.R[:, 2] * fruit.radii[2] * 0.9, 0.0018))
    if fruits:
        lv = blades.vertices.reshape(nl, -1, 3)
        folded = _leaves_inside(lv, [f.hull(0.003) for f in fruits])
        lv[folded] = lv[folded, :1]
        blades = Mesh(lv.reshape(-1, 3), blades.triangles)
    per_leaflet = (detail.leaf_grid[0] - 1) * (detail.leaf_grid[1] - 1) * 2
    # every compound leaf is one object: its leaflets are consecutive in the batch
    per_leaf = per_leaflet * v.leaflets
    n_leaves = nl // v.leaflets
    albedo = np.stack([_jitter(v.leaf_colour, 0.08, rng) for _ in range(n_leaves)])
    leaf_group = ObjectGroup(
        "leaf", blades, np.full(n_leaves, per_leaf, np.int64), albedo, texture=0.08, grain=0.12
    )
    fruit_group = _fruit_group(fruits, labels, clusters, template, rng, gloss=0.7)
    return _finish(v.name, [_stem_group(sk, v.stem_colour, detail, rng), leaf_group, fruit_group])


# ----------------------------------------------------------------------------- lab plant


def grow_lab_plant(rng: np.random.Generator, detail: Detail = FULL_DETAIL) -> Plant:
    """A synthetic (artificial) lab plant: pepper architecture with glossy uniform leaves, bearing
    bell peppers and limes (limes hang where a pepper would; green limes among green leaves are
    the hard case of colour segmentation)."""
    v = PepperVariant(
        **{
            **PEPPER_COMPACT.__dict__,
            "name": "lab_plant",
            "leaf_colour": (0.18, 0.42, 0.12),
            "fruit_probability": 0.95,
        }
    )
    plant = grow_pepper(
        v, rng, detail, fruit_kinds=(("red_pepper", 0.4), ("yellow_pepper", 0.2), ("lime", 0.4))
    )
    groups = []
    for g in plant.groups:
        if g.kind != "fruit" or "lime" not in (g.label or []):
            groups.append(g)
            continue
        groups.extend(_limes_from(g, rng, detail))
    return Plant(plant.variant, groups, plant.height)


def _limes_from(g: ObjectGroup, rng: np.random.Generator, detail: Detail) -> list[ObjectGroup]:
    """Replace the fruits labelled ``lime`` in a pepper fruit group by small round limes hung at
    the same stem end."""
    is_lime = np.array([lab == "lime" for lab in g.label])
    t = M.sphere_template(*detail.fruit_grid)
    nv = len(t.directions)
    verts = g.mesh.vertices.reshape(g.num_objects, nv, 3)
    small = M.sphere_template(*detail.small_fruit_grid)
    out = []
    keep = ~is_lime
    if keep.any():
        out.append(
            dataclasses.replace(
                g,
                mesh=M.batch(verts[keep], t.triangles),
                tri_counts=g.tri_counts[keep],
                albedo=g.albedo[keep],
                cluster=g.cluster[keep],
                label=[lab for lab, k in zip(g.label, keep) if k],
            )
        )
    idx = np.nonzero(is_lime)[0]
    top = verts[idx, 0]  # template vertex 0 is the stem end
    n = len(idx)
    r = rng.uniform(0.024, 0.03, n)
    radii = np.stack([r, r, r * rng.uniform(1.05, 1.15, n)], 1)
    centres = top - UP * radii[:, 2:3]
    R = np.stack([M.rotation_z(a) for a in rng.uniform(0, 2 * np.pi, n)])
    mesh = M.deformed_ellipsoids(small, centres, R, radii, _round_radial(small, n, 0.0, rng))
    albedo = np.stack([_jitter(FRUIT_COLOURS["lime"], 0.06, rng) for _ in range(n)])
    out.append(
        ObjectGroup(
            "fruit",
            mesh,
            np.full(n, len(small.triangles), np.int64),
            albedo,
            texture=0.04,
            gloss=0.4,
            smooth=True,
            grain=0.08,
            cluster=g.cluster[idx],
            label=["lime"] * n,
        )
    )
    return out


VARIANTS = {"pepper_compact": PEPPER_COMPACT, "pepper_tall": PEPPER_TALL, "tomato": TOMATO}
"""Crop variants by name."""


def grow(variant: str, rng: np.random.Generator, detail: Detail = FULL_DETAIL) -> Plant:
    """A plant of the named variant (``pepper_compact``, ``pepper_tall``, ``tomato``, ``lab_plant``)."""
    if variant == "lab_plant":
        return grow_lab_plant(rng, detail)
    if variant not in VARIANTS:
        raise ValueError(f"unknown plant variant {variant!r}; known: {', '.join([*VARIANTS, 'lab_plant'])}")
    spec = VARIANTS[variant]
    if isinstance(spec, TomatoVariant):
        return grow_tomato(spec, rng, detail)
    return grow_pepper(spec, rng, detail)
