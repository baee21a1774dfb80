"""Scene assembly: plants, pots, ground and surroundings placed in the world, each object with a
semantic class and an instance id, and the fruit ground truth (surface points, volumes, centroids).

World frame (every simulated scene): z up, metres; the (first) mapped row runs along +x on the
line y = 0, its first plant's stem at x = 0, further rows at +y; y points to the left of a robot
driving along +x; the ground is the plane z = 0. This module builds geometry only; it neither
renders nor adds noise.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from octosplat.core.types import SemanticClass
from octosplat.sim import meshing as M
from octosplat.sim.meshing import Mesh, ObjectGroup
from octosplat.sim.plants import Plant

POT_HEIGHT = 0.22
"""Height of a plant pot; the soil surface (a plant's stem base) is 0.02 m below its rim."""
SOIL_LEVEL = POT_HEIGHT - 0.02

SEMANTIC_OF_KIND = {"fruit": int(SemanticClass.FRUIT), "leaf": int(SemanticClass.LEAF)}
"""Organ kind -> semantic class; every other kind (stems, pots, ground, walls) is background."""

TRANSLUCENT_KINDS = {"leaf": 0.35}
"""Share of light a kind lets through to its unlit side."""

SEAMLESS_KINDS = {"ground", "wall"}
"""Kinds whose colour varies smoothly with position, so that tiles join without seams."""


@dataclass
class FruitTruth:
    """Ground truth of every fruit in the mapped area (rest pose, world frame).

    Attributes:
        instance_ids: [F] int64 instance id of each fruit (as in ``GroundTruth.instances``).
        volumes: [F] float64 volume of each closed fruit mesh, cubic metres.
        centroids: [F, 3] float64 volumetric centroids, metres.
        areas: [F] float64 surface areas, square metres.
        clusters: [F] int64 fruit-cluster id (fruits of one truss or touching fruits share one).
        plants: [F] int64 index of the plant bearing each fruit.
        labels: [F] fruit sub-kinds (``red_pepper``, ``red_tomato``, ``lime`` ...).
        points: [N, 3] float64 points uniformly covering all fruit surfaces, metres.
        point_fruit: [N] int64 index into the fruit arrays of each point.
    """

    instance_ids: np.ndarray
    volumes: np.ndarray
    centroids: np.ndarray
    areas: np.ndarray
    clusters: np.ndarray
    plants: np.ndarray
    labels: list[str]
    points: np.ndarray
    point_fruit: np.ndarray

    @property
    def count(self) -> int:
        """Number of fruits F."""
        return int(len(self.instance_ids))


@dataclass
class WorldMesh:
    """Everything the renderer needs, as flat arrays.

    Attributes:
        vertices: [V, 3] float32 positions, metres.
        triangles: [T, 3] uint32 vertex indices.
        tri_instance: [T] int32 instance id of each triangle.
        vertex_albedo: [V, 3] float32 colour of each vertex (object albedo with texture variation).
        vertex_normals: [V, 3] float32 unit normals (used where an instance is shaded smooth).
        instance_class: [I] int64 semantic class per instance.
        instance_kind: [I] kind name per instance.
        instance_plant: [I] int64 plant index per instance (-1 for fixtures).
        instance_gloss: [I] float32 specular strength.
        instance_translucency: [I] float32 light passed to the unlit side.
        instance_smooth: [I] bool shade with interpolated vertex normals.
        instance_grain: [I] float32 amplitude of the per-pixel surface grain.
        vertex_plant: [V] int64 plant index per vertex (-1 for fixtures), for sway.
        vertex_height: [V] float32 height above the plant's stem base over plant height, for sway.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    tri_instance: np.ndarray
    vertex_albedo: np.ndarray
    vertex_normals: np.ndarray
    instance_class: np.ndarray
    instance_kind: list[str]
    instance_plant: np.ndarray
    instance_gloss: np.ndarray
    instance_translucency: np.ndarray
    instance_smooth: np.ndarray
    instance_grain: np.ndarray
    vertex_plant: np.ndarray
    vertex_height: np.ndarray

    @property
    def num_instances(self) -> int:
        """Number of instances I."""
        return int(len(self.instance_class))


@dataclass
class _Entry:
    group: ObjectGroup
    semantic: int | None  # None: from the kind
    plant: int
    base_z: float
    plant_height: float
    mapped: bool


@dataclass
class World:
    """A scene under construction: add plants and fixtures, then :meth:`build`.

    Attributes:
        seed: seeds the texture variation and the fruit surface sampling.
        entries: what was added, in instance-id order.
        plant_poses: [4, 4] pose of each added plant (index = plant id).
        plant_variants: variant name of each added plant (same index).
    """

    seed: int = 0
    entries: list[_Entry] = field(default_factory=list)
    plant_poses: list[np.ndarray] = field(default_factory=list)
    plant_variants: list[str] = field(default_factory=list)

    def add_plant(self, plant: Plant, T_world_plant: np.ndarray, mapped: bool = True) -> int:
        """Place ``plant`` at ``T_world_plant``; outside the mapped area all its parts are background.

        Returns:
            The plant's index.
        """
        index = len(self.plant_poses)
        self.plant_poses.append(np.asarray(T_world_plant, np.float64))
        self.plant_variants.append(plant.variant)
        moved = plant.transformed(T_world_plant)
        background = None if mapped else int(SemanticClass.BACKGROUND)
        for g in moved.groups:
            self.entries.append(
                _Entry(g, background, index, float(T_world_plant[2, 3]), plant.height, mapped)
            )
        return index

    def add_fixture(self, group: ObjectGroup) -> None:
        """Add static background objects (pots, ground, walls)."""
        self.entries.append(_Entry(group, int(SemanticClass.BACKGROUND), -1, 0.0, 1.0, False))

    # -- building ------------------------------------------------------------------------------
    def build(self) -> WorldMesh:
        """Flatten everything into one mesh with per-triangle instance ids and colours."""
        rng = np.random.default_rng([self.seed, 7])
        verts, tris, tri_inst, v_alb = [], [], [], []
        cls, kind, plant, gloss, transl, smooth, grain = [], [], [], [], [], [], []
        v_plant, v_height = [], []
        v_off, next_id = 0, 0
        for e in self.entries:
            g = e.group
            n = g.num_objects
            ids = next_id + np.repeat(np.arange(n), g.tri_counts)
            verts.append(g.mesh.vertices)
            tris.append(g.mesh.triangles + v_off)
            tri_inst.append(ids)
            v_obj = np.zeros(len(g.mesh.vertices), np.int64)  # object of each vertex
            v_obj[g.mesh.triangles.ravel()] = np.repeat(ids - next_id, 3)
            nv = len(v_obj)
            if g.kind in SEAMLESS_KINDS:  # large surfaces: variation as a smooth function of position
                jitter, hue = _smooth_variation(g.mesh.vertices, g.texture, rng)
            else:
                jitter = 1.0 + g.texture * rng.standard_normal((nv, 1))
                hue = 1.0 + 0.25 * g.texture * rng.standard_normal((nv, 3))
            v_alb.append(np.clip(g.albedo[v_obj] * jitter * hue, 0.0, 1.0))
            sem = (
                SEMANTIC_OF_KIND.get(g.kind, int(SemanticClass.BACKGROUND))
                if e.semantic is None
                else e.semantic
            )
            cls += [sem] * n
            kind += [g.kind] * n
            plant += [e.plant] * n
            gloss += [g.gloss] * n
            transl += [TRANSLUCENT_KINDS.get(g.kind, 0.0)] * n
            smooth += [g.smooth] * n
            grain += [g.grain] * n
            v_plant.append(np.full(len(g.mesh.vertices), e.plant))
            rel = (g.mesh.vertices[:, 2] - e.base_z) / max(e.plant_height, 1e-6)
            v_height.append(np.clip(rel, 0.0, None) if e.plant >= 0 else np.zeros(len(rel)))
            v_off += len(g.mesh.vertices)
            next_id += n
        V = np.concatenate(verts)
        T = np.concatenate(tris)
        return WorldMesh(
            vertices=V.astype(np.float32),
            triangles=T.astype(np.uint32),
            tri_instance=np.concatenate(tri_inst).astype(np.int32),
            vertex_albedo=np.concatenate(v_alb).astype(np.float32),
            vertex_normals=vertex_normals(V, T).astype(np.float32),
            instance_class=np.asarray(cls, np.int64),
            instance_kind=kind,
            instance_plant=np.asarray(plant, np.int64),
            instance_gloss=np.asarray(gloss, np.float32),
            instance_translucency=np.asarray(transl, np.float32),
            instance_smooth=np.asarray(smooth, bool),
            instance_grain=np.asarray(grain, np.float32),
            vertex_plant=np.concatenate(v_plant).astype(np.int64),
            vertex_height=np.concatenate(v_height).astype(np.float32),
        )

    def fruit_truth(
        self,
        point_spacing: float = 0.002,
        cluster_link: float = 0.01,
        plants: Collection[int] | None = None,
    ) -> FruitTruth:
        """Ground truth of the fruits of the mapped plants.

        Args:
            point_spacing: mean spacing of the surface points, metres: each fruit gets
                ``ceil(area / point_spacing**2)`` area-weighted samples.
            cluster_link: fruits whose surfaces come closer than this (metres, by bounding
                spheres of the meshes) join one cluster, on top of the trusses they grew on.
            plants: only the fruits of these plants (indices into ``plant_poses``; one crop row's,
                say); None: of every mapped plant. Instance ids stay those of the whole world.
        """
        rng = np.random.default_rng([self.seed, 11])
        ids, vols, cents, areas, clusters, bearers, labels, pts, owner = [], [], [], [], [], [], [], [], []
        next_id, truss = 0, []
        wanted = None if plants is None else {int(p) for p in plants}
        for e in self.entries:
            g = e.group
            if g.kind == "fruit" and e.mapped and (wanted is None or e.plant in wanted):
                for i, m in enumerate(g.object_meshes()):
                    ids.append(next_id + i)
                    vols.append(M.closed_volume(m))
                    cents.append(M.closed_centroid(m))
                    area = float(M.triangle_areas(m).sum())
                    areas.append(area)
                    bearers.append(e.plant)
                    truss.append((e.plant, int(g.cluster[i]) if g.cluster is not None else i))
                    labels.append(g.label[i] if g.label else "fruit")
                    k = int(np.ceil(area / point_spacing**2))
                    pts.append(M.sample_surface(m, k, rng))
                    owner.append(np.full(k, len(ids) - 1))
            next_id += g.num_objects
        if not ids:
            z3 = np.zeros((0, 3))
            return FruitTruth(
                np.zeros(0, np.int64),
                np.zeros(0),
                z3,
                np.zeros(0),
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
                [],
                z3,
                np.zeros(0, np.int64),
            )
        cents_a = np.array(cents)
        clusters = _cluster_fruits(pts, truss, cluster_link)
        return FruitTruth(
            instance_ids=np.asarray(ids, np.int64),
            volumes=np.asarray(vols),
            centroids=cents_a,
            areas=np.asarray(areas),
            clusters=clusters,
            plants=np.asarray(bearers, np.int64),
            labels=labels,
            points=np.concatenate(pts),
            point_fruit=np.concatenate(owner).astype(np.int64),
        )


def join_truths(parts: Sequence[FruitTruth]) -> FruitTruth:
    """One :class:`FruitTruth` of the fruits of ``parts`` (each crop row's, say), in order: fruit
    arrays and points concatenated, point owners and cluster ids offset so that they stay
    distinct."""
    if len(parts) == 1:
        return parts[0]
    offsets = np.cumsum([0] + [t.count for t in parts])
    cluster_offsets = np.cumsum([0] + [int(t.clusters.max()) + 1 if t.count else 0 for t in parts])
    return FruitTruth(
        instance_ids=np.concatenate([t.instance_ids for t in parts]).astype(np.int64),
        volumes=np.concatenate([t.volumes for t in parts]),
        centroids=np.concatenate([t.centroids for t in parts]).reshape(-1, 3),
        areas=np.concatenate([t.areas for t in parts]),
        clusters=np.concatenate([t.clusters + c for t, c in zip(parts, cluster_offsets)]).astype(np.int64),
        plants=np.concatenate([t.plants for t in parts]).astype(np.int64),
        labels=[label for t in parts for label in t.labels],
        points=np.concatenate([t.points for t in parts]).reshape(-1, 3),
        point_fruit=np.concatenate([t.point_fruit + o for t, o in zip(parts, offsets)]).astype(np.int64),
    )


def _cluster_fruits(points: list[np.ndarray], truss: list[tuple[int, int]], link: float) -> np.ndarray:
    """Connected components of fruits joined by a shared truss or surfaces within ``link`` m."""
    n = len(points)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if truss[i] == truss[j]]
    trees = [cKDTree(p) for p in points]
    lo = np.array([p.min(axis=0) for p in points])
    hi = np.array([p.max(axis=0) for p in points])
    for i in range(n):
        near = np.nonzero(np.all(lo <= hi[i] + link, axis=1) & np.all(hi >= lo[i] - link, axis=1))[0]
        for j in near[near > i]:
            d, _ = trees[j].query(points[i][::7], k=1, distance_upper_bound=link)
            if np.isfinite(d).any():
                pairs.append((i, j))
    from scipy.sparse import coo_matrix

    if pairs:
        a, b = np.array(pairs).T
        graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    else:
        graph = coo_matrix((n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _smooth_variation(
    points: np.ndarray, amount: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Brightness [V, 1] and hue [V, 3] factors from random plane waves (wavelengths 0.3-2 m)."""
    k = rng.normal(size=(6, 3)) * [1, 1, 0.5]
    k *= (2 * np.pi / rng.uniform(0.3, 2.0, 6) / np.linalg.norm(k, axis=1))[:, None]
    phase = rng.uniform(0, 2 * np.pi, 6)
    waves = np.sin(points @ k.T + phase)  # [V, 6]
    jitter = 1.0 + amount * waves[:, :3].mean(axis=1, keepdims=True) * 1.7
    hue = 1.0 + 0.5 * amount * waves[:, 3:] * [1.0, 0.8, 0.6]
    return jitter, hue


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """[V, 3] area-weighted unit vertex normals (zero where a vertex has no triangle)."""
    v = vertices[triangles]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    out = np.zeros_like(vertices, dtype=np.float64)
    for k in range(3):
        for c in range(3):
            out[:, c] += np.bincount(triangles[:, k], weights=fn[:, c], minlength=len(vertices))
    n = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(n > 0, out / np.maximum(n, 1e-20), 0.0)


# ----------------------------------------------------------------------------- fixtures


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """[4, 4] pose at (x, y, z) rotated by ``yaw`` radians about +z."""
    T = np.eye(4)
    T[:3, :3] = M.rotation_z(yaw)
    T[:3, 3] = (x, y, z)
    return T


def pots(
    centres: np.ndarray, rng: np.random.Generator, colour=(0.05, 0.05, 0.05), sides: int = 20
) -> list[ObjectGroup]:
    """Plastic pots (open truncated cones) with a soil disk, one instance each, at ``centres`` [P, 2]."""
    n = len(centres)
    ring_r = np.array([0.095, 0.112, 0.128, 0.132])
    ring_z = np.array([0.0, 0.5 * POT_HEIGHT, POT_HEIGHT - 0.012, POT_HEIGHT])
    base = np.concatenate([np.asarray(centres), np.zeros((n, 1))], axis=1)
    paths = base[:, None, :] + ring_z[None, :, None] * np.array([0, 0, 1.0])
    walls = M.tubes(paths, np.broadcast_to(ring_r, (n, 4)), sides)
    # soil: a fan disk just below the rim
    ang = 2 * np.pi * np.arange(sides) / sides
    disk = np.concatenate(
        [[[0, 0, 0]], np.stack([0.12 * np.cos(ang), 0.12 * np.sin(ang), np.zeros(sides)], 1)]
    )
    disk_tris = np.stack([np.zeros(sides, int), 1 + np.arange(sides), 1 + (np.arange(sides) + 1) % sides], 1)
    soil = M.batch(base[:, None, :] + disk[None] + [0, 0, SOIL_LEVEL], disk_tris)
    per_wall = len(walls.triangles) // n
    return [
        ObjectGroup(
            "pot",
            walls,
            np.full(n, per_wall),
            np.tile(np.asarray(colour, np.float32), (n, 1)),
            0.02,
            gloss=0.15,
            grain=0.04,
        ),
        ObjectGroup(
            "soil", soil, np.full(n, sides), np.tile(np.float32([0.20, 0.14, 0.10]), (n, 1)), 0.2, grain=0.35
        ),
    ]


def ground(
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    colour,
    tile: float = 0.5,
    cell: float = 0.1,
    texture: float = 0.12,
    grain: float = 0.3,
    far: float = 24.0,
    far_tile: float = 4.0,
) -> list[ObjectGroup]:
    """The ground z = 0: ``tile``-metre square instances of ``cell``-metre quads over the given
    ranges (snapped out to the ``far_tile`` grid; the cell size is the resolution of the baked
    shadows) and one instance of coarse tiles around them out to ``far`` metres.

    Compact triangles keep the ray-cast tree tight; the fine texture is per-pixel grain.
    """

    def tiles(x0, x1, y0, y1, size, k):
        xs, ys = np.arange(x0, x1 - 1e-9, size), np.arange(y0, y1 - 1e-9, size)
        corners = np.array([[x, y, 0.0] for x in xs for y in ys])
        g = np.linspace(0.0, size, k + 1)
        gx, gy = np.meshgrid(g, g, indexing="ij")
        local = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
        tris = M.grid_triangles(k + 1, k + 1)[:, [0, 2, 1]]  # wound to face +z
        return M.batch(corners[:, None, :] + local[None], tris), len(corners), len(tris)

    # snap the near area outwards to the coarse grid so that the coarse tiles around it fit exactly
    x0, y0 = (np.floor(np.array([x_range[0], y_range[0]]) / far_tile) * far_tile).tolist()
    x1, y1 = (np.ceil(np.array([x_range[1], y_range[1]]) / far_tile) * far_tile).tolist()
    near, n_near, per = tiles(x0, x1, y0, y1, tile, max(1, int(round(tile / cell))))
    outer, n_outer, _ = tiles(x0 - far, x1 + far, y0 - far, y1 + far, far_tile, 2)
    cells = outer.vertices.reshape(n_outer, -1, 3)
    centre = cells[:, :, :2].mean(axis=1)
    inside = (centre[:, 0] > x0) & (centre[:, 0] < x1) & (centre[:, 1] > y0) & (centre[:, 1] < y1)
    outer = M.batch(cells[~inside], M.grid_triangles(3, 3)[:, [0, 2, 1]])
    c = np.asarray(colour, np.float32)
    return [
        ObjectGroup("ground", near, np.full(n_near, per), np.tile(c, (n_near, 1)), texture, grain=grain),
        ObjectGroup(
            "ground", outer, np.array([len(outer.triangles)]), (c * 0.95)[None], texture, grain=grain
        ),
    ]


def wall(
    p0: np.ndarray,
    p1: np.ndarray,
    height: float,
    colour,
    cell: float = 0.5,
    texture: float = 0.02,
    grain: float = 0.03,
) -> ObjectGroup:
    """A vertical wall from ``p0`` to ``p1`` (ground points [2]) up to ``height`` metres, one instance."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1 - p0))
    nu, nv = max(2, int(length / cell) + 1), max(2, int(height / cell) + 1)
    u, v = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, height, nv), indexing="ij")
    xy = p0[None] + u.ravel()[:, None] * (p1 - p0)[None]
    verts = np.concatenate([xy, v.ravel()[:, None]], axis=1)
    tris = M.grid_triangles(nu, nv)
    return ObjectGroup(
        "wall",
        Mesh(verts, tris),
        np.array([len(tris)]),
        np.asarray(colour, np.float32)[None],
        texture,
        grain=grain,
    )
