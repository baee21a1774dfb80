"""Fruit clustering, convex-hull volumes and the paper's count/volume accuracy."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.eval.phenotyping import (
    FRUITS_CSV_FIELDS,
    PhenotypingConfig,
    accuracy,
    convex_hull_volume,
    match_fruits,
    phenotype,
    phenotyping_accuracy,
    radius_outlier_mask,
    statistical_outlier_mask,
)


def _sphere_surface(n: int, radius: float, centre=(0.0, 0.0, 0.0), seed: int = 0) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(centre) + radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_hull_volume_of_sampled_sphere_approaches_analytic() -> None:
    r = 0.04  # a pepper-sized fruit
    vol, degenerate = convex_hull_volume(_sphere_surface(4000, r))
    exact = 4.0 / 3.0 * math.pi * r**3
    assert not degenerate
    assert vol < exact and vol == pytest.approx(exact, rel=0.01)  # inscribed polytope: slightly smaller


def test_hull_volume_of_cube_is_exact() -> None:
    s = 0.05
    rng = np.random.default_rng(1)
    corners = np.array([[x, y, z] for x in (0, s) for y in (0, s) for z in (0, s)], dtype=float)
    inside = rng.uniform(0, s, size=(200, 3))
    vol, degenerate = convex_hull_volume(np.vstack([corners, inside]))
    assert vol == pytest.approx(s**3, rel=1e-9) and not degenerate


@pytest.mark.parametrize(
    "pts",
    [
        np.zeros((3, 3)),
        np.c_[np.random.default_rng(2).uniform(size=(50, 2)), np.zeros(50)],  # planar
        np.outer(np.linspace(0, 1, 20), [1.0, 2.0, 3.0]),  # collinear
        np.zeros((10, 3)),  # all the same point
    ],
)
def test_degenerate_hulls_have_zero_volume(pts: np.ndarray) -> None:
    assert convex_hull_volume(pts) == (0.0, True)


def test_two_fruits_are_found_with_centroids_and_volumes() -> None:
    r1, r2 = 0.035, 0.025
    c1, c2 = np.array([0.1, 0.5, 1.0]), np.array([0.3, 0.5, 1.1])
    a = _sphere_surface(1500, r1, c1, seed=3)
    b = _sphere_surface(800, r2, c2, seed=4)
    res = phenotype(np.vstack([b, a]))
    assert res.count == 2 and res.degenerate_hulls == 0 and res.noise_points == 0
    big, small = res.fruits  # largest first
    assert big.num_points == 1500 and small.num_points == 800
    assert np.allclose(big.centroid, c1, atol=2e-3) and np.allclose(small.centroid, c2, atol=2e-3)
    assert big.volume == pytest.approx(4 / 3 * math.pi * r1**3, rel=0.02)
    assert small.volume == pytest.approx(4 / 3 * math.pi * r2**3, rel=0.03)
    assert res.total_volume == pytest.approx(big.volume + small.volume)
    assert np.array_equal(res.labels[:800], np.ones(800)) and np.all(res.labels[800:] == 0)
    rows = res.rows()
    assert list(rows[0]) == list(FRUITS_CSV_FIELDS) and rows[0]["id"] == 0
    assert res.centroids.shape == (2, 3)


def test_noise_denoising_and_nonfinite_points_are_counted() -> None:
    fruit = _sphere_surface(1000, 0.03, (0, 0, 0), seed=5)
    far = np.array([[1.0, 1.0, 1.0], [-1.0, 0.5, 0.0]])  # isolated points: DBSCAN noise
    bad = np.array([[np.nan, 0.0, 0.0]])
    pts = np.vstack([fruit, far, bad])
    res = phenotype(pts)
    assert res.count == 1 and res.noise_points == 2 and res.nonfinite_points == 1
    assert res.labels[-1] == -3 and np.all(res.labels[-3:-1] == -1)
    den = phenotype(pts, PhenotypingConfig(denoise="both"))
    assert den.removed_by_denoise >= 2 and den.noise_points == 0 and den.count == 1
    assert np.all(den.labels[-3:-1] == -2)


def test_outlier_masks() -> None:
    fruit = _sphere_surface(500, 0.03, seed=6)
    pts = np.vstack([fruit, [[0.5, 0.5, 0.5]]])
    assert statistical_outlier_mask(pts, 20, 2.0)[-1] == np.False_
    assert statistical_outlier_mask(pts, 20, 2.0)[:-1].mean() > 0.95
    keep = radius_outlier_mask(pts, 0.04, 10)
    assert not keep[-1] and keep[:-1].all()
    assert radius_outlier_mask(np.zeros((0, 3))).shape == (0,)


def test_planar_cluster_volume_zero_with_warning(caplog: pytest.LogCaptureFixture) -> None:
    g = np.linspace(0, 0.05, 12)
    plane = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    pts = np.c_[plane, np.full(len(plane), 0.7)]
    with caplog.at_level(logging.WARNING, logger="octosplat.eval.phenotyping"):
        res = phenotype(pts)
    assert res.count == 1 and res.fruits[0].volume == 0.0 and res.fruits[0].degenerate
    assert res.degenerate_hulls == 1 and "no 3-D hull" in caplog.text


def test_empty_and_too_sparse_clouds_have_no_fruit() -> None:
    assert phenotype(np.zeros((0, 3))).count == 0
    assert phenotype([]).total_volume == 0.0
    sparse = phenotype(np.random.default_rng(7).uniform(0, 5, size=(30, 3)))
    assert sparse.count == 0 and sparse.noise_points == 30
    with pytest.raises(ValidationError, match="points"):
        phenotype(np.zeros((4, 2)))


def test_accuracy_formula() -> None:
    assert accuracy(10, 8) == pytest.approx(0.8)
    assert accuracy(10, 12) == pytest.approx(0.8)  # symmetric in the error
    assert accuracy(10, 25) == 0.0  # clamped, never negative
    assert accuracy(0, 0) == 1.0 and accuracy(0, 2) == 0.0
    with pytest.raises(ValidationError, match="accuracy.gt"):
        accuracy(-1, 2)
    with pytest.raises(ValidationError, match="accuracy.est"):
        accuracy(1, float("nan"))


def test_phenotyping_accuracy_against_true_fruits() -> None:
    a = _sphere_surface(1500, 0.035, (0.0, 0, 0), seed=8)
    b = _sphere_surface(1500, 0.035, (0.2, 0, 0), seed=9)
    res = phenotype(np.vstack([a, b]))
    true_v = 4 / 3 * math.pi * 0.035**3
    acc = phenotyping_accuracy(res, [true_v, true_v, true_v, true_v])  # two fruits were never seen
    assert acc["count_accuracy"] == pytest.approx(0.5) and acc["gt_count"] == 4 and acc["est_count"] == 2
    assert acc["volume_accuracy"] == pytest.approx(res.total_volume / (4 * true_v), rel=1e-9)


def test_match_fruits_pairs_nearest_and_reports_misses() -> None:
    est = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 5, 5]])
    gt = np.array([[1.01, 0, 0], [0.02, 0, 0], [3.0, 0, 0]])
    m = match_fruits(est, gt, max_distance=0.05)
    assert sorted(map(tuple, m.pairs.tolist())) == [(0, 1), (1, 0)]
    assert m.unmatched_est == [2] and m.unmatched_gt == [2]
    assert np.allclose(sorted(m.distances), [0.01, 0.02])
    assert match_fruits(np.zeros((0, 3)), gt).unmatched_gt == [0, 1, 2]


def test_small_clusters_are_fragments_not_fruits():
    rng = np.random.default_rng(3)
    big = rng.normal([0, 0, 0], 0.01, (400, 3))
    small = rng.normal([0.3, 0, 0], 0.004, (30, 3))
    pts = np.concatenate([big, small])
    assert phenotype(pts, PhenotypingConfig()).count == 2
    r = phenotype(pts, PhenotypingConfig(min_cluster_points=100))
    assert r.count == 1 and r.fruits[0].num_points == 400
    assert (r.labels == -1).sum() >= 30


def test_fragments_below_the_volume_fraction_are_not_fruits() -> None:
    # Four fruits of 4-5 cm radius and three thin leaf patches mislabelled as fruit; dense or sparse
    # sampling must not matter, because the rule compares hull volumes, not point counts.
    rng = np.random.default_rng(4)
    for n in (600, 3000):
        fruits = [
            _sphere_surface(n, r, (0.3 * i, 0, 0), seed=i) for i, r in enumerate((0.04, 0.045, 0.05, 0.042))
        ]
        patches = [
            np.c_[rng.uniform(0, 0.03, (n // 3, 2)), rng.uniform(0, 0.003, n // 3)] + [0.3 * i, 0.5, 0]
            for i in range(3)
        ]
        pts = np.concatenate(fruits + patches)
        assert phenotype(pts, PhenotypingConfig()).count == 7
        r = phenotype(pts, PhenotypingConfig(min_volume_fraction=0.2))
        assert r.count == 4
        assert all(abs(f.centroid[1]) < 0.01 for f in r.fruits)  # the spheres, not the patches
        assert (r.labels == -1).sum() >= 3 * (n // 3) - 3  # patch points became noise
        assert sorted(r.labels[r.labels >= 0].tolist()) == sorted(
            np.repeat(np.arange(4), [f.num_points for f in r.fruits]).tolist()
        )
