"""Truss tomatoes: a single stem with compound leaves and fruits in tight touching clusters
(packed spheres that never overlap), the case that makes fruit counting hard.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octosplat.sim import meshing as M
from octosplat.sim.meshing import Mesh, ObjectGroup
from octosplat.sim.organs import (
    FULL_DETAIL,
    GOLDEN_ANGLE,
    UP,
    Detail,
    PlacedFruit,
    Plant,
    Skeleton,
    cross3,
    finish,
    jitter,
    leaves_inside,
    make_fruit_group,
    pick,
    round_radial,
    stem_group,
    unit,
    wander_path,
)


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
    d = unit(direction)
    side = unit(cross3(d, UP) + 1e-6)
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
) -> list[PlacedFruit]:
    """One truss of touching fruits clear of ``obstacles`` [P, 3] (each with its ``clearance``).

    Fruits that would cut an obstacle are dropped and the rest packed again (three rounds), and
    only the fruits connected to the truss's first fruit by touching chains are kept.
    """
    keep = np.arange(len(radii))
    placed: list[PlacedFruit] = []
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
            fruit = PlacedFruit.make(t, c, R, ax, radial[i])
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
    sk = Skeleton()
    n_pts = max(detail.tube_points * 2, 6)
    path = wander_path(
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
        rachis = wander_path(p, out * np.cos(rise) + UP * np.sin(rise), L, 5, 0.05, -0.18, rng)
        sk.paths.append(rachis)
        sk.radii.append(np.linspace(0.004, 0.002, len(rachis)))
        pairs = (v.leaflets - 1) // 2
        for j in range(pairs + 1):
            frac = 0.35 + 0.65 * j / max(pairs, 1)
            k = min(int(frac * (len(rachis) - 1)), len(rachis) - 2)
            q, tan = rachis[k], unit(rachis[k + 1] - rachis[k])
            lat = unit(cross3(tan, UP) + 1e-6)
            size = (0.065 + 0.035 * frac) * young
            dirs = [tan] if j == pairs else [unit(lat + 0.3 * tan), unit(-lat + 0.3 * tan)]
            for d in dirs:
                d = unit(d + rng.normal(scale=0.12, size=3) + [0, 0, rng.uniform(-0.1, 0.2)])
                nrm = unit(UP - (UP @ d) * d + rng.normal(scale=0.2, size=3))
                nrm = unit(nrm - (nrm @ d) * d)
                leaflet_sites.append(
                    (np.stack([d, cross3(nrm, d), nrm], 1), q, size * rng.uniform(0.85, 1.15))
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
    fruits: list[PlacedFruit] = []
    labels, clusters = [], []
    obstacles, clearance = sk.stem_points()
    for p, out, cid in truss_specs:
        n = int(rng.integers(v.truss_size[0], v.truss_size[1] + 1))
        radii = rng.uniform(*v.fruit_radius, n)
        radial = round_radial(template, n, 0.03, rng)
        ped_end = p + out * rng.uniform(0.05, 0.08) - UP * 0.03
        sk.twigs.append((p, ped_end, 0.003))
        kind = pick(v.fruit_kinds, rng)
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
        folded = leaves_inside(lv, [f.hull(0.003) for f in fruits])
        lv[folded] = lv[folded, :1]
        blades = Mesh(lv.reshape(-1, 3), blades.triangles)
    per_leaflet = (detail.leaf_grid[0] - 1) * (detail.leaf_grid[1] - 1) * 2
    # every compound leaf is one object: its leaflets are consecutive in the batch
    per_leaf = per_leaflet * v.leaflets
    n_leaves = nl // v.leaflets
    albedo = np.stack([jitter(v.leaf_colour, 0.08, rng) for _ in range(n_leaves)])
    leaf_group = ObjectGroup(
        "leaf", blades, np.full(n_leaves, per_leaf, np.int64), albedo, texture=0.08, grain=0.12
    )
    fruit_group = make_fruit_group(fruits, labels, clusters, template, rng, gloss=0.7)
    return finish(v.name, [stem_group(sk, v.stem_colour, detail, rng), leaf_group, fruit_group])
