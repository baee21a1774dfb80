"""Procedural plants: determinism, closed non-overlapping fruits, tight tomato clusters."""

from __future__ import annotations

import numpy as np
import pytest

from octosplat.sim import meshing as M
from octosplat.sim import plants as P


@pytest.mark.parametrize("variant", ["pepper_compact", "pepper_tall", "tomato", "lab_plant"])
def test_same_generator_state_gives_the_same_plant(variant) -> None:
    a = P.grow(variant, np.random.default_rng([3, 1]))
    b = P.grow(variant, np.random.default_rng([3, 1]))
    c = P.grow(variant, np.random.default_rng([3, 2]))
    assert [g.kind for g in a.groups] == [g.kind for g in b.groups]
    for ga, gb in zip(a.groups, b.groups):
        assert np.array_equal(ga.mesh.vertices, gb.mesh.vertices)
        assert np.array_equal(ga.albedo, gb.albedo)
    assert a.num_triangles != c.num_triangles or not np.array_equal(
        a.groups[0].mesh.vertices, c.groups[0].mesh.vertices
    )


def _fruits(plant):
    return [m for g in plant.groups if g.kind == "fruit" for m in g.object_meshes()]


@pytest.mark.parametrize(
    "variant,height", [("pepper_compact", (0.6, 1.0)), ("pepper_tall", (0.8, 1.25)), ("tomato", (0.9, 1.45))]
)
def test_variants_differ_in_height_and_carry_fruit(variant, height) -> None:
    for seed in range(3):
        plant = P.grow(variant, np.random.default_rng(seed))
        assert height[0] <= plant.height <= height[1]
        fruits = _fruits(plant)
        assert len(fruits) >= 1
        leaves = next(g for g in plant.groups if g.kind == "leaf")
        assert leaves.num_objects >= 10


def test_fruit_volumes_are_those_of_real_fruit() -> None:
    pepper = [M.closed_volume(m) for m in _fruits(P.grow("pepper_tall", np.random.default_rng(0)))]
    tomato = [M.closed_volume(m) for m in _fruits(P.grow("tomato", np.random.default_rng(0)))]
    assert all(120e-6 < v < 500e-6 for v in pepper)  # bell peppers: 120-500 ml
    assert all(20e-6 < v < 110e-6 for v in tomato)  # truss tomatoes: 20-110 ml


def _bounding_spheres(plant):
    out = []
    for m in _fruits(plant):
        c = M.closed_centroid(m)
        out.append((c, np.linalg.norm(m.vertices[np.unique(m.triangles)] - c, axis=1).max()))
    return out


@pytest.mark.parametrize("variant", ["pepper_compact", "pepper_tall", "lab_plant"])
def test_pepper_fruits_do_not_overlap(variant) -> None:
    for seed in range(3):
        s = _bounding_spheres(P.grow(variant, np.random.default_rng(seed)))
        for i in range(len(s)):
            for j in range(i + 1, len(s)):
                assert np.linalg.norm(s[i][0] - s[j][0]) > s[i][1] + s[j][1] - 1e-3


def test_tomato_trusses_are_tight_touching_clusters() -> None:
    plant = P.grow("tomato", np.random.default_rng(1))
    g = next(g for g in plant.groups if g.kind == "fruit")
    meshes = g.object_meshes()
    centres = np.array([M.closed_centroid(m) for m in meshes])
    # equatorial radius: the fruit's largest horizontal extent about its centre
    radii = np.array(
        [
            np.linalg.norm(m.vertices[np.unique(m.triangles)] - c, axis=1).max()
            for m, c in zip(meshes, centres)
        ]
    )
    for cid in np.unique(g.cluster):
        idx = np.flatnonzero(g.cluster == cid)
        if len(idx) < 2:
            continue
        gaps = []
        for i in idx:
            d = [np.linalg.norm(centres[i] - centres[j]) - radii[i] - radii[j] for j in idx if j != i]
            gaps.append(min(d))
        gaps = np.array(gaps)
        assert gaps.min() > -0.012  # bounding spheres of oblate fruit may overlap a little, meshes do not
        assert np.all(gaps < 0.006)  # every fruit touches (within 6 mm) another of its truss
