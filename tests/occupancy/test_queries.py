"""Frontiers, ray runs and collision queries on constructed maps."""

import itertools

import numpy as np
import pytest
from occupancy_scenes import depth_frame

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.interfaces import FREE, OCCUPIED, UNKNOWN
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.occupancy.frontiers import cluster_centroids, frontier_mask

RES = 0.05
ORIGIN = np.array([0.0123, 0.0177, 0.0211])


def brute_force_frontiers(states):
    out = np.zeros(states.shape, bool)
    X, Y, Z = states.shape
    for i, j, k in itertools.product(range(X), range(Y), range(Z)):
        if states[i, j, k] != FREE:
            continue
        seen = set()
        for di, dj, dk in itertools.product((-1, 0, 1), repeat=3):
            a, b, c = i + di, j + dj, k + dk
            inside = 0 <= a < X and 0 <= b < Y and 0 <= c < Z
            seen.add(states[a, b, c] if inside else UNKNOWN)
        out[i, j, k] = OCCUPIED in seen and UNKNOWN in seen
    return out


def test_frontiers_on_a_constructed_box():
    # a 9^3 block of unknown space; a free 5^3 box inside it with an occupied slab on one face
    states = np.full((9, 9, 9), UNKNOWN, np.int8)
    states[2:7, 2:7, 2:7] = FREE
    states[2:7, 2:7, 6] = OCCUPIED
    mask = frontier_mask(states)
    np.testing.assert_array_equal(mask, brute_force_frontiers(states))
    # exactly the free voxels of the box's outer shell that touch the occupied slab
    expected = np.zeros_like(mask)
    expected[2:7, 2:7, 5] = True
    expected[3:6, 3:6, 5] = False
    np.testing.assert_array_equal(mask, expected)


def test_frontier_mask_matches_brute_force_on_random_volumes():
    rng = np.random.default_rng(0)
    states = rng.choice([UNKNOWN, FREE, OCCUPIED], size=(7, 6, 5), p=[0.3, 0.5, 0.2]).astype(np.int8)
    np.testing.assert_array_equal(frontier_mask(states), brute_force_frontiers(states))


def test_voxel_grid_clustering():
    pts = np.array([[0.01, 0.01, 0.01], [0.05, 0.02, 0.03], [0.31, 0.01, 0.01], [0.9, 0.9, 0.9]])
    c = cluster_centroids(pts, 0.2, min_points=1)
    np.testing.assert_allclose(c, [[0.03, 0.015, 0.02], [0.31, 0.01, 0.01], [0.9, 0.9, 0.9]])
    assert len(cluster_centroids(pts, 0.2, min_points=2)) == 1
    assert cluster_centroids(np.zeros((0, 3)), 0.2).shape == (0, 3)


def wall_map(res=RES, distance=0.6):
    m = SemanticVoxelMap(
        SemanticVoxelConfig(resolution=res, frontier_cluster_size=0.1, frontier_min_voxels=1)
    )
    T = look_at(ORIGIN, ORIGIN + [1.0, 0.0, 0.0])
    m.integrate(depth_frame(np.full((24, 32), distance, np.float32), T, np.ones((24, 32), np.int64)))
    return m


def test_map_frontiers_are_free_voxels_next_to_the_wall_and_the_unknown():
    m = wall_map()
    fv = m.frontier_voxels()
    assert len(fv) > 0
    wall_x = np.floor((ORIGIN[0] + 0.6) / RES)
    assert np.all(m.state(fv) == FREE)
    assert np.all(np.floor(fv[:, 0] / RES) >= wall_x - 1)  # only right in front of the wall
    offsets = np.array(list(itertools.product((-1, 0, 1), repeat=3))) * RES
    for p in fv:
        s = m.state(p + offsets)
        assert OCCUPIED in s and UNKNOWN in s
    centroids = m.frontiers()
    assert 0 < len(centroids) <= len(fv)
    assert np.all(np.abs(centroids[:, 0] - (wall_x - 0.5) * RES) < 0.1)
    empty = SemanticVoxelMap(SemanticVoxelConfig())
    assert empty.frontiers().shape == (0, 3)


def test_cast_stops_at_the_first_occupied_voxel():
    m = wall_map()
    wall_x = int(np.floor((ORIGIN[0] + 0.6) / RES))
    o = ORIGIN + [0.0, 0.0, 0.0]
    runs = m.cast(np.stack([o, o, o]), np.array([[1.0, 0, 0], [2.0, 0, 0], [-1.0, 0, 0]]), [2.0, 0.3, 0.5])
    assert runs.num_rays == 3
    r0 = slice(runs.offsets[0], runs.offsets[1])
    keys0 = np.floor(runs.centers[r0] / RES).astype(int)
    np.testing.assert_array_equal(keys0[:, 0], np.arange(wall_x + 1))  # origin voxel ... the wall
    assert np.all(runs.state[r0][:-1] == FREE) and runs.state[r0][-1] == OCCUPIED
    # the range limit: voxels entered within 0.3 m (unnormalised direction accepted)
    r1 = slice(runs.offsets[1], runs.offsets[2])
    assert runs.offsets[2] - runs.offsets[1] == int(np.floor((ORIGIN[0] + 0.3) / RES)) + 1
    assert np.all(runs.state[r1] == FREE)
    # behind the camera: unknown space, prior probabilities
    r2 = slice(runs.offsets[2], runs.offsets[3])
    assert np.all(runs.state[r2][1:] == UNKNOWN)
    np.testing.assert_allclose(runs.p_occ[r2][1:], 0.5)
    np.testing.assert_allclose(
        runs.class_probs[r2][1:], [[0.5, 1 / 6, 1 / 6, 1 / 6]] * (runs.offsets[3] - runs.offsets[2] - 1)
    )
    np.testing.assert_allclose(runs.class_probs.sum(axis=1), 1.0)
    assert np.all(runs.p_occ[runs.state == OCCUPIED] > 0.5) and np.all(runs.p_occ[runs.state == FREE] < 0.5)


def test_cast_rejects_bad_rays():
    m = wall_map()
    with pytest.raises(ValidationError, match="directions"):
        m.cast(np.zeros((1, 3)), np.zeros((1, 3)), 1.0)
    with pytest.raises(ValidationError, match="max_range"):
        m.cast(np.zeros((1, 3)), np.ones((1, 3)), np.nan)
    with pytest.raises(ValidationError, match="origins"):
        m.cast(np.full((1, 3), np.inf), np.ones((1, 3)), 1.0)
    empty = SemanticVoxelMap(SemanticVoxelConfig()).cast(np.zeros((2, 3)), np.ones((2, 3)), 0.2)
    assert np.all(empty.state == UNKNOWN) and empty.num_rays == 2


def test_sphere_collisions_against_occupied_and_unknown_space():
    m = wall_map()
    wall_face = np.floor((ORIGIN[0] + 0.6) / RES) * RES  # x of the wall voxels' near face
    free_point = ORIGIN + [0.3, 0.0, 0.0]
    assert not m.collides(free_point[None], 0.0)[0]
    assert not m.collides(free_point[None], 0.1)[0]
    near_wall = np.array([wall_face - 0.04, ORIGIN[1], ORIGIN[2]])
    assert not m.collides(near_wall[None], 0.03)[0]
    assert m.collides(near_wall[None], 0.05)[0]  # reaches the wall
    assert m.collides(np.array([[0.3, 5.0, 0.0]]), 0.0)[0]  # unknown space
    assert m.collides(np.array([[np.nan, 0.0, 0.0]]), 0.0)[0]
    with pytest.raises(ValidationError, match="radius"):
        m.collides(free_point[None], -1.0)


def test_segment_collisions():
    m = wall_map()
    a = ORIGIN + [0.25, 0.0, 0.0]
    assert not m.segment_collides(a, ORIGIN + [0.4, 0.0, 0.0], 0.02)
    assert m.segment_collides(a, ORIGIN + [0.9, 0.0, 0.0], 0.0)  # through the wall
    starts = np.stack([a, a, a])
    ends = np.stack([ORIGIN + [0.4, 0, 0], ORIGIN + [0.4, 0.6, 0], ORIGIN + [0.9, 0, 0]])
    np.testing.assert_array_equal(m.segments_collide(starts, ends, 0.0), [False, True, True])
