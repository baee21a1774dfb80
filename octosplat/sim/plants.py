"""Procedural crop plants as triangle meshes: two bell-pepper variants, a tomato and a lab plant.

A plant is grown in its own frame (origin at the stem base on the soil, z up, metres) from a
random generator, so that the same generator state always gives the same plant. Stems, leaves
and fruits come back as :class:`~octosplat.sim.meshing.ObjectGroup` s; semantics are the world's
business. Fruits are closed, non-overlapping surfaces (their volume is exact).
"""

from __future__ import annotations

import numpy as np

from octosplat.sim.organs import FRUIT_COLOURS, FULL_DETAIL, LOW_DETAIL, Detail, Plant
from octosplat.sim.pepper import PEPPER_COMPACT, PEPPER_TALL, PepperVariant, grow_lab_plant, grow_pepper
from octosplat.sim.tomato import TOMATO, TomatoVariant, grow_tomato

__all__ = [
    "FRUIT_COLOURS",
    "FULL_DETAIL",
    "LOW_DETAIL",
    "PEPPER_COMPACT",
    "PEPPER_TALL",
    "TOMATO",
    "VARIANTS",
    "Detail",
    "PepperVariant",
    "Plant",
    "TomatoVariant",
    "grow",
    "grow_lab_plant",
    "grow_pepper",
    "grow_tomato",
]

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
