"""Where things stand in each simulated scene: the six greenhouse crop rows of the paper (one, or
several side by side), the lab with four synthetic plants, and the greenhouse with eight potted
bell peppers.

Every layout is a pure function of its arguments (rows, replica, seed): plant models come from
(seed, row, plant), plant orientations from (seed, row, replica, plant), so the five replicas
of a row share their plants and differ in how each plant is turned, as in the paper. World
frame: z up, metres, the (first) mapped row along +x on y = 0, further rows at +y
(see :mod:`octosplat.sim.world`).
"""

from __future__ import annotations

from collections.abc import Sequence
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


@dataclass(frozen=True)
class RowSpan:
    """Where one mapped crop row stands.

    Attributes:
        row: the row's number (greenhouse rows 1-6; 1 in the scenes of one row).
        start: [3] start of the row's centre line on the ground (first plant), metres.
        end: [3] end of it (last plant), metres.
        half_width: distance from the centre line to the outer plant stems, metres (0 for a
            single line of plants, half the gap for two lines of pots).
        plant_height: mean height of the row's plants above the ground, metres.
        plants: indices of the row's plants in the world (``World.plant_poses``).
    """

    row: int
    start: np.ndarray
    end: np.ndarray
    half_width: float
    plant_height: float
    plants: tuple[int, ...]


@dataclass
class Layout:
    """A placed scene.

    Attributes:
        world: the geometry, not yet flattened.
        rows: the mapped rows, in the order they stand (along +y).
        lighting: sun and sky of the scene.
    """

    world: W.World
    rows: list[RowSpan]
    lighting: Lighting

    @property
    def row_start(self) -> np.ndarray:
        """[3] start of the first mapped row's centre line on the ground, metres."""
        return self.rows[0].start

    @property
    def row_end(self) -> np.ndarray:
        """[3] end of the first mapped row's centre line, metres."""
        return self.rows[0].end

    @property
    def half_width(self) -> float:
        """Half width of the first mapped row, metres."""
        return self.rows[0].half_width

    @property
    def plant_height(self) -> float:
        """Mean plant height of the first mapped row, metres."""
        return self.rows[0].plant_height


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


def _crop_row(world: W.World, row: int, replica: int, seed: int, y: float, plant_spacing: float) -> RowSpan:
    """Place greenhouse row ``row`` (its plants and pots) on the line at ``y``, plants every
    ``plant_spacing`` m from x = 0."""
    variant, n = ROW_VARIANTS[row], ROW_PLANTS[row]
    yaw = _yaws(np.random.default_rng([seed, row, replica, 2]), n)
    xs = np.arange(n) * plant_spacing
    heights, plants = [], []
    for i, x in enumerate(xs):
        plant = P.grow(variant, np.random.default_rng([seed, row, i, 1]))
        heights.append(plant.height)
        plants.append(world.add_plant(plant, W.pose(x, y, W.SOIL_LEVEL, yaw[i])))
    for g in W.pots(np.stack([xs, np.full(n, y)], 1), np.random.default_rng([seed, row, 3])):
        world.add_fixture(g)
    return RowSpan(
        row,
        np.array([0.0, y, 0.0]),
        np.array([xs[-1], y, 0.0]),
        0.0,
        float(np.mean(heights)) + W.SOIL_LEVEL,
        tuple(plants),
    )


def check_greenhouse_rows(rows: Sequence[int]) -> list[int]:
    """``rows`` as a list after checking it names greenhouse rows, each once.

    Raises:
        ValueError: for an empty list, a row outside 1..6 or a row listed twice.
    """
    rows = [int(r) for r in rows]
    if not rows:
        raise ValueError("at least one row is needed, got []")
    for r in rows:
        if r not in ROW_VARIANTS:
            raise ValueError(f"row {r} is not a greenhouse row (rows are 1..{NUM_ROWS}), got {rows}")
    twice = sorted({r for r in rows if rows.count(r) > 1})
    if twice:
        raise ValueError(f"row {twice[0]} is listed more than once, got {rows}")
    return rows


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
    return greenhouse_rows([row], replica, seed, plant_spacing, row_spacing, neighbours)


def greenhouse_rows(
    rows: Sequence[int],
    replica: int,
    seed: int,
    plant_spacing: float = 0.5,
    row_spacing: float = 2.0,
    neighbours: bool = True,
) -> Layout:
    """Several of the paper's greenhouse crop rows side by side in one world, in one replica.

    The i-th row of ``rows`` stands on y = i * ``row_spacing`` (the first on y = 0) with plants
    every ``plant_spacing`` m from x = 0, each row with the plants and orientations it has alone
    (:func:`greenhouse_row`); background rows of the outer rows' crops stand one ``row_spacing``
    beyond them. One row gives exactly :func:`greenhouse_row`'s world.

    Raises:
        ValueError: for an empty list, an unknown row or a row listed twice.
    """
    rows = check_greenhouse_rows(rows)
    world = W.World(seed=seed * 1000 + rows[0] * 10 + replica)
    spans = [_crop_row(world, r, replica, seed, i * row_spacing, plant_spacing) for i, r in enumerate(rows)]
    x_end = max(span.end[0] for span in spans)
    y_last = spans[-1].start[1]
    x_range = (-1.0, x_end + 1.0)
    if neighbours:
        outer = ((-row_spacing, rows[0]), (y_last + row_spacing, rows[-1]))
        for side, (y, r) in enumerate(outer):
            _neighbour_row(world, ROW_VARIANTS[r], y, x_range, plant_spacing, (seed, r, replica, 10 + side))
    y_range = (-row_spacing - 0.5, y_last + row_spacing + 0.5)
    for g in W.ground((-1.5, x_end + 1.5), y_range, (0.36, 0.28, 0.21)):
        world.add_fixture(g)
    return Layout(world, spans, Lighting(sun_elevation_deg=60.0, sun_azimuth_deg=35.0))


def lab(replica: int, seed: int, plant_spacing: float = 0.5) -> Layout:
    """The lab: four synthetic plants bearing bell peppers and limes in a line ``plant_spacing``
    m apart, on a grey floor between white walls, lit from above."""
    n = 4
    world = W.World(seed=seed * 1000 + 700 + replica)
    yaw = _yaws(np.random.default_rng([seed, 70, replica, 2]), n)
    xs = np.arange(n) * plant_spacing
    heights, plants = [], []
    for i, x in enumerate(xs):
        plant = P.grow("lab_plant", np.random.default_rng([seed, 70, i, 1]))
        heights.append(plant.height)
        plants.append(world.add_plant(plant, W.pose(x, 0.0, W.SOIL_LEVEL, yaw[i])))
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
    span = RowSpan(
        1,
        np.zeros(3),
        np.array([xs[-1], 0.0, 0.0]),
        0.0,
        float(np.mean(heights)) + W.SOIL_LEVEL,
        tuple(plants),
    )
    return Layout(world, [span], Lighting(sun_elevation_deg=78.0, sun_azimuth_deg=20.0, sun=0.6, ambient=0.7))


def greenhouse_pots(replica: int, seed: int, plant_spacing: float = 0.5, row_gap: float = 0.5) -> Layout:
    """The real greenhouse's setup: eight potted bell peppers (green, red and yellow fruits) in two
    rows of four, ``plant_spacing`` m apart, the rows ``row_gap`` m apart on either side of y = 0;
    the robot drives around the pair. Other crop rows stand 2.5 m away."""
    world = W.World(seed=seed * 1000 + 800 + replica)
    xs = np.arange(4) * plant_spacing
    yaw = _yaws(np.random.default_rng([seed, 80, replica, 2]), 8)
    kinds = np.random.default_rng([seed, 80, 4]).integers(0, 2, 8)
    heights, centres, plants = [], [], []
    for r, y in enumerate((-row_gap / 2, row_gap / 2)):
        for i, x in enumerate(xs):
            k = 4 * r + i
            variant = P.PEPPER_COMPACT if kinds[k] == 0 else P.PEPPER_TALL
            plant = P.grow_pepper(variant, np.random.default_rng([seed, 80, k, 1]), fruit_kinds=POTS_FRUITS)
            heights.append(plant.height)
            plants.append(world.add_plant(plant, W.pose(x, y, W.SOIL_LEVEL, yaw[k])))
            centres.append((x, y))
    for g in W.pots(np.array(centres), np.random.default_rng([seed, 80, 3])):
        world.add_fixture(g)
    for side, y in enumerate((-2.5, 2.5)):
        _neighbour_row(
            world, "pepper_tall", y, (-1.0, xs[-1] + 1.0), 0.5, (seed, 80, replica, 10 + side), POTS_FRUITS
        )
    for g in W.ground((-1.5, xs[-1] + 1.5), (-3.0, 3.0), (0.50, 0.50, 0.48), texture=0.08, grain=0.25):
        world.add_fixture(g)
    span = RowSpan(
        1,
        np.zeros(3),
        np.array([xs[-1], 0.0, 0.0]),
        row_gap / 2,
        float(np.mean(heights)) + W.SOIL_LEVEL,
        tuple(plants),
    )
    return Layout(world, [span], Lighting(sun_elevation_deg=48.0, sun_azimuth_deg=120.0))
