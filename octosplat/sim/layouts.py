"""Where things stand in each simulated scene: the six greenhouse crop rows of the paper, the lab
with four synthetic plants, and the greenhouse with eight potted bell peppers.

Every layout is a pure function of its arguments (row, replica, seed): plant models come from
(seed, row, plant), plant orientations from (seed, row, replica, plant), so the five replicas
of a row share their plants and differ in how each plant is turned, as in the paper. World
frame: z up, metres, the mapped row along +x on y = 0 (see :mod:`octosplat.sim.world`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octosplat.sim import plants as P
from octosplat.sim import world as W
from octosplat.sim.render import Lighting

ROW_VARIANTS = {
    1: "pepper_compact",
    2: "pepper_compact",
    3: "pepper_tall",
    4: "pepper_tall",
    5: "tomato",
    6: "tomato",
}
"""Crop variant of each greenhouse row: two bell-pepper variants, rows 5-6 tomato."""

ROW_PLANTS = {1: 5, 2: 4, 3: 5, 4: 4, 5: 5, 6: 4}
"""Plants in each greenhouse row (four or five, as in the paper)."""

NUM_ROWS, NUM_REPLICAS = 6, 5
"""Rows and replicas of the paper's simulation study (30 scenes)."""

POTS_FRUITS = (("green_pepper", 1.0), ("red_pepper", 1.0), ("yellow_pepper", 1.0))
"""Fruit colours of the potted greenhouse plants."""


@dataclass
class Layout:
    """A placed scene.

    Attributes:
        world: the geometry, not yet flattened.
        row_start: [3] start of the mapped row's centre line on the ground (first plant), metres.
        row_end: [3] end of it (last plant), metres.
        half_width: distance from the centre line to the outer plant stems, metres (0 for a
            single line of plants, half the gap for two lines of pots).
        plant_height: mean height of the mapped plants above the ground, metres.
        lighting: sun and sky of the scene.
    """

    world: W.World
    row_start: np.ndarray
    row_end: np.ndarray
    half_width: float
    plant_height: float
    lighting: Lighting


def _yaws(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.0, 2.0 * np.pi, n)


def _neighbour_row(
    world: W.World,
    variant: str,
    y: float,
    x_range: tuple[float, float],
    spacing: float,
    seed: tuple,
    fruit_kinds=None,
) -> None:
    """A row of low-detail plants at ``y`` beyond the mapping range: background in the labels."""
    xs = np.arange(x_range[0], x_range[1] + 1e-9, spacing)
    yaw = _yaws(np.random.default_rng([*seed, 1]), len(xs))
    for j, x in enumerate(xs):
        rng = np.random.default_rng([*seed, 2, j])
        if variant.startswith("pepper") and fruit_kinds is not None:
            plant = P.grow_pepper(P.VARIANTS[variant], rng, P.LOW_DETAIL, fruit_kinds=fruit_kinds)
        else:
            plant = P.grow(variant, rng, P.LOW_DETAIL)
        world.add_plant(plant, W.pose(x, y, W.SOIL_LEVEL, yaw[j]), mapped=False)
    for g in W.pots(np.stack([xs, np.full_like(xs, y)], 1), np.random.default_rng([*seed, 3])):
        world.add_fixture(g)


def greenhouse_row(
    row: int,
    replica: int,
    seed: int,
    plant_spacing: float = 0.5,
    row_spacing: float = 2.0,
    neighbours: bool = True,
) -> Layout:
    """One of the paper's six greenhouse crop rows, in one of five replicas.

    The mapped row stands on y = 0 with plants every ``plant_spacing`` m from x = 0; rows of the
    same crop stand at y = +-``row_spacing`` (beyond the 1 m mapping range of a camera in the aisle).
    """
    if row not in ROW_VARIANTS:
        raise ValueError(f"row must be in 1..{NUM_ROWS}, got {row}")
    variant, n = ROW_VARIANTS[row], ROW_PLANTS[row]
    world = W.World(seed=seed * 1000 + row * 10 + replica)
    yaw = _yaws(np.random.default_rng([seed, row, replica, 2]), n)
    xs = np.arange(n) * plant_spacing
    heights = []
    for i, x in enumerate(xs):
        plant = P.grow(variant, np.random.default_rng([seed, row, i, 1]))
        heights.append(plant.height)
        world.add_plant(plant, W.pose(x, 0.0, W.SOIL_LEVEL, yaw[i]))
    for g in W.pots(np.stack([xs, np.zeros(n)], 1), np.random.default_rng([seed, row, 3])):
        world.add_fixture(g)
    x_range = (-1.0, xs[-1] + 1.0)
    if neighbours:
        for side, y in enumerate((-row_spacing, row_spacing)):
            _neighbour_row(world, variant, y, x_range, plant_spacing, (seed, row, replica, 10 + side))
    for g in W.ground((-1.5, xs[-1] + 1.5), (-row_spacing - 0.5, row_spacing + 0.5), (0.36, 0.28, 0.21)):
        world.add_fixture(g)
    return Layout(
        world,
        np.array([0.0, 0.0, 0.0]),
        np.array([xs[-1], 0.0, 0.0]),
        0.0,
        float(np.mean(heights)) + W.SOIL_LEVEL,
        Lighting(sun_elevation_deg=60.0, sun_azimuth_deg=35.0),
    )


def lab(replica: int, seed: int, plant_spacing: float = 0.5) -> Layout:
    """The lab: four synthetic plants bearing bell peppers and limes in a line ``plant_spacing``
    m apart, on a grey floor between white walls, lit from above."""
    n = 4
    world = W.World(seed=seed * 1000 + 700 + replica)
    yaw = _yaws(np.random.default_rng([seed, 70, replica, 2]), n)
    xs = np.arange(n) * plant_spacing
    heights = []
    for i, x in enumerate(xs):
        plant = P.grow("lab_plant", np.random.default_rng([seed, 70, i, 1]))
        heights.append(plant.height)
        world.add_plant(plant, W.pose(x, 0.0, W.SOIL_LEVEL, yaw[i]))
    for g in W.pots(
        np.stack([xs, np.zeros(n)], 1), np.random.default_rng([seed, 70, 3]), colour=(0.55, 0.30, 0.18)
    ):
        world.add_fixture(g)
    x0, x1, y = -1.6, xs[-1] + 1.6, 1.8
    for g in W.ground((x0, x1), (-y, y), (0.52, 0.53, 0.55), texture=0.05, grain=0.15):
        world.add_fixture(g)
    wall = (0.86, 0.86, 0.83)
    for p0, p1 in (((x0, -y), (x1, -y)), ((x1, -y), (x1, y)), ((x1, y), (x0, y)), ((x0, y), (x0, -y))):
        world.add_fixture(W.wall(np.array(p0), np.array(p1), 2.6, wall))
    return Layout(
        world,
        np.zeros(3),
        np.array([xs[-1], 0.0, 0.0]),
        0.0,
        float(np.mean(heights)) + W.SOIL_LEVEL,
        Lighting(sun_elevation_deg=78.0, sun_azimuth_deg=20.0, sun=0.6, ambient=0.7),
    )


def greenhouse_pots(replica: int, seed: int, plant_spacing: float = 0.5, row_gap: float = 0.5) -> Layout:
    """The real greenhouse's setup: eight potted bell peppers (green, red and yellow fruits) in two
    rows of four, ``plant_spacing`` m apart, the rows ``row_gap`` m apart on either side of y = 0;
    the robot drives around the pair. Other crop rows stand 2.5 m away."""
    world = W.World(seed=seed * 1000 + 800 + replica)
    xs = np.arange(4) * plant_spacing
    yaw = _yaws(np.random.default_rng([seed, 80, replica, 2]), 8)
    kinds = np.random.default_rng([seed, 80, 4]).integers(0, 2, 8)
    heights, centres = [], []
    for r, y in enumerate((-row_gap / 2, row_gap / 2)):
        for i, x in enumerate(xs):
            k = 4 * r + i
            variant = P.PEPPER_COMPACT if kinds[k] == 0 else P.PEPPER_TALL
            plant = P.grow_pepper(variant, np.random.default_rng([seed, 80, k, 1]), fruit_kinds=POTS_FRUITS)
            heights.append(plant.height)
            world.add_plant(plant, W.pose(x, y, W.SOIL_LEVEL, yaw[k]))
            centres.append((x, y))
    for g in W.pots(np.array(centres), np.random.default_rng([seed, 80, 3])):
        world.add_fixture(g)
    for side, y in enumerate((-2.5, 2.5)):
        _neighbour_row(
            world, "pepper_tall", y, (-1.0, xs[-1] + 1.0), 0.5, (seed, 80, replica, 10 + side), POTS_FRUITS
        )
    for g in W.ground((-1.5, xs[-1] + 1.5), (-3.0, 3.0), (0.50, 0.50, 0.48), texture=0.08, grain=0.25):
        world.add_fixture(g)
    return Layout(
        world,
        np.zeros(3),
        np.array([xs[-1], 0.0, 0.0]),
        row_gap / 2,
        float(np.mean(heights)) + W.SOIL_LEVEL,
        Lighting(sun_elevation_deg=48.0, sun_azimuth_deg=120.0),
    )
