"""Bell peppers: two crop variants (compact, tall and dense) and the synthetic lab plant that
bears peppers and limes. Dichotomous branching, ovate leaves, blocky pendant fruits at the forks,
each beside its fork and clear of stems and of the other fruits.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from octosplat.sim import meshing as M
from octosplat.sim.meshing import ObjectGroup
from octosplat.sim.organs import (
    FRUIT_COLOURS,
    FULL_DETAIL,
    GOLDEN_ANGLE,
    UP,
    Detail,
    PlacedFruit,
    Plant,
    Skeleton,
    cross3,
    drop_leaves_inside,
    finish,
    jitter,
    leaves_at,
    make_fruit_group,
    pepper_radial,
    pick,
    round_radial,
    stem_group,
    unit,
    wander_path,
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


# ----------------------------------------------------------------------------- pepper


def _grow_branch(
    sk: Skeleton,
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
    path = wander_path(start, direction, length, detail.tube_points, 0.12, 0.10, rng)
    sk.paths.append(path)
    sk.radii.append(np.linspace(radius, radius * 0.75, len(path)))
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    n_leaves = max(1, int(arc[-1] / v.leaf_spacing))
    az0 = rng.uniform(0, 2 * np.pi)
    tangent = unit(path[-1] - path[0])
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


def _place_pepper_fruits(sk: Skeleton, v: PepperVariant, t: M.SphereTemplate, rng: np.random.Generator):
    """Pendant fruits at the forks, each beside its fork, clear of stems and of one another."""
    stem_pts, stem_r = sk.stem_points()
    placed: list[PlacedFruit] = []
    labels: list[str] = []
    for node, _ in sk.fork_nodes:
        if rng.random() > v.fruit_probability:
            continue
        length, width = rng.uniform(*v.fruit_length), rng.uniform(*v.fruit_width)
        radii = np.array([width / 2, width / 2 * rng.uniform(0.9, 1.0), length / 2])
        radial = pepper_radial(t, 1, rng)[0]
        for _ in range(8):
            az = rng.uniform(0, 2 * np.pi)
            out = np.array([np.cos(az), np.sin(az), 0.0])
            tilt = rng.uniform(0.0, 0.35)
            axis = unit(UP * np.cos(tilt) + out * np.sin(tilt))  # stem end up, leaning outwards
            R = M.axis_angle(cross3(UP, axis) + 1e-9, [np.arccos(np.clip(axis @ UP, -1, 1))])[0]
            R = R @ M.rotation_z(rng.uniform(0, 2 * np.pi))
            probe = PlacedFruit.make(t, np.zeros(3), R, radii, radial)
            offset = probe.extents[:2].max() + 0.012
            drop = rng.uniform(0.015, 0.03)
            fruit = PlacedFruit.make(
                t, node + out * offset - UP * (drop + probe.extents[2]), R, radii, radial
            )
            c, Rf, semi = fruit.hull(0.004)
            local = (stem_pts - c) @ Rf / (semi + stem_r[:, None])
            if np.any(np.sum(local**2, axis=1) < 1.0) or fruit.centre[2] - fruit.bound < 0.06:
                continue
            if not fruit.clear_of(placed, 0.004):
                continue
            placed.append(fruit)
            labels.append(pick(v.fruit_kinds, rng))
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
    sk = Skeleton()
    trunk = height * rng.uniform(*v.first_fork)
    rest = height - trunk
    level_len = rest / sum(0.78**k for k in range(v.levels + 1)) * 1.15
    lean = rng.normal(scale=0.08, size=3)
    path = wander_path(np.zeros(3), UP + lean * [1, 1, 0], trunk, detail.tube_points, 0.04, 0.1, rng)
    sk.paths.append(path)
    sk.radii.append(np.linspace(0.011, 0.009, len(path)))
    for i in range(1, 5):  # leaves on the trunk
        p = path[int((len(path) - 1) * i / 5)]
        az = rng.uniform(0, 2 * np.pi)
        sk.leaf_sites.append((p, np.array([np.cos(az), np.sin(az), 0.3]), 0.9))
    tangent = unit(path[-1] - path[-2])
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
    leaves, twigs, albedo = leaves_at(sk.leaf_sites, v.leaf_length, v.leaf_colour, detail, rng)
    sk.twigs.extend(twigs)
    leaves, albedo = drop_leaves_inside(leaves, albedo, [f.hull(0.005) for f in fruits])
    per_leaf = (detail.leaf_grid[0] - 1) * (detail.leaf_grid[1] - 1) * 2
    leaf_group = ObjectGroup(
        "leaf", leaves, np.full(len(albedo), per_leaf, np.int64), albedo, texture=0.08, grain=0.12
    )
    fruit_group = make_fruit_group(fruits, labels, list(range(len(fruits))), template, rng, gloss=0.5)
    return finish(v.name, [stem_group(sk, v.stem_colour, detail, rng), leaf_group, fruit_group])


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
    mesh = M.deformed_ellipsoids(small, centres, R, radii, round_radial(small, n, 0.0, rng))
    albedo = np.stack([jitter(FRUIT_COLOURS["lime"], 0.06, rng) for _ in range(n)])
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
