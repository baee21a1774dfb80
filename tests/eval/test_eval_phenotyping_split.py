"""Splitting DBSCAN clusters of touching fruits (``PhenotypingConfig.split_merged``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError as PydanticValidationError

from octosplat.eval.phenotyping import PhenotypingConfig, convex_hull_volume, hull_depth, phenotype
from octosplat.eval.phenotyping import _hull as hull_of

PLAIN = PhenotypingConfig(split_merged=False)


def _ellipsoid_shell(
    n: int, axes: tuple[float, float, float], centre, seed: int, noise: float = 0.001
) -> np.ndarray:
    """[n, 3] points on an ellipsoid surface (semi-axes ``axes``, metres) with Gaussian jitter,
    like the centres of a map's fruit Gaussians (about 1-2 mm apart at these counts)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(centre) + v * np.asarray(axes) + rng.normal(0.0, noise, (n, 3))


def _ellipsoid_volume(axes: tuple[float, float, float]) -> float:
    return 4.0 / 3.0 * math.pi * float(np.prod(axes))


def test_two_touching_peppers_come_out_as_two_with_their_volumes() -> None:
    a_axes, b_axes = (0.04, 0.04, 0.045), (0.037, 0.04, 0.042)  # 8 cm across, touching at x = 0
    a = _ellipsoid_shell(2500, a_axes, (-0.04, 0.0, 0.6), seed=1)
    b = _ellipsoid_shell(2300, b_axes, (0.037, 0.0, 0.6), seed=2)
    pts = np.vstack([a, b])
    assert phenotype(pts, PLAIN).count == 1  # DBSCAN alone merges them
    res = phenotype(pts)
    assert res.count == 2
    by_x = sorted(res.fruits, key=lambda f: f.centroid[0])
    for fruit, axes, centre_x in zip(by_x, (a_axes, b_axes), (-0.04, 0.037)):
        assert fruit.volume == pytest.approx(_ellipsoid_volume(axes), rel=0.15)
        assert fruit.centroid[0] == pytest.approx(centre_x, abs=0.006)
    # nearly every point went to its own fruit
    left = res.labels == by_x[0].id
    assert left[:2500].mean() > 0.95 and left[2500:].mean() < 0.05


def test_two_touching_peppers_seen_from_one_side_are_split() -> None:
    # a mapped fruit is often only seen from the aisle: keep the halves facing -y
    axes = (0.04, 0.04, 0.045)
    a = _ellipsoid_shell(3000, axes, (-0.04, 0.0, 0.6), seed=3)
    b = _ellipsoid_shell(3000, axes, (0.04, 0.0, 0.6), seed=4)
    pts = np.vstack([a[a[:, 1] < 0.01], b[b[:, 1] < 0.01]])
    assert phenotype(pts, PLAIN).count == 1
    res = phenotype(pts)
    assert res.count == 2
    assert sorted(f.centroid[0] < 0 for f in res.fruits) == [False, True]


@pytest.mark.parametrize("axes", [(0.04, 0.04, 0.045), (0.03, 0.04, 0.055)])
def test_a_single_fruit_stays_one(axes: tuple[float, float, float]) -> None:
    pts = _ellipsoid_shell(4000, axes, (0.5, 0.2, 0.7), seed=5, noise=0.002)
    res = phenotype(pts)
    assert res.count == 1 and res.noise_points == 0 and res.fruits[0].num_points == 4000
    assert res.fruits[0].volume == convex_hull_volume(pts)[0]


def test_three_touching_tomatoes_in_a_truss_come_out_as_three() -> None:
    radii = (0.024, 0.021, 0.023)  # 4-5 cm tomatoes, each touching the other two
    centres = np.array([[0.0, 0.0, 0.5], [0.045, 0.0, 0.5], [0.0225, 0.0, 0.54]])
    parts = [
        _ellipsoid_shell(1200, (r, r, r), c, seed=10 + i) for i, (r, c) in enumerate(zip(radii, centres))
    ]
    pts = np.vstack(parts)
    assert phenotype(pts, PLAIN).count == 1
    res = phenotype(pts)
    assert res.count == 3
    found = np.array(sorted(f.centroid.tolist() for f in res.fruits))
    assert np.allclose(found, np.array(sorted(centres.tolist())), atol=0.006)
    # each volume as the hull of that tomato's own points (jitter inflates small hulls alike)
    for f in res.fruits:
        own = parts[int(np.argmin(np.linalg.norm(centres - f.centroid, axis=1)))]
        assert f.volume == pytest.approx(convex_hull_volume(own)[0], rel=0.15)
    assert phenotype(pts, PLAIN).total_volume > 1.3 * sum(convex_hull_volume(p)[0] for p in parts)


def test_the_split_search_densifies_a_disconnected_neighbour_graph(monkeypatch) -> None:
    """Two fruit caps a few millimetres apart (their contact unseen): each point's 10 nearest
    neighbours lie on its own cap, so that graph has two components and no spectral cut; the
    search takes more neighbours until the graph is connected and cuts between the caps."""
    import octosplat.eval.phenotyping as ph

    r = 0.023
    rng = np.random.default_rng(7)
    caps = []
    for sign in (-1.0, 1.0):
        v = rng.normal(size=(4000, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        cap = np.array([sign * r, 0.0, 0.5]) + r * v
        caps.append(cap[(cap[:, 1] < 0.0) & (sign * cap[:, 0] > 0.004)][:700])
    X = np.vstack(caps)
    truth = np.repeat([0, 1], [len(caps[0]), len(caps[1])])
    rule = ph._SplitRule(
        concavity=0.0, max_solidity=1.0, neck_depth=0.0, neck_contrast=1.0, max_parts=2,
        min_part_volume=0.0, min_thickness=0.0, min_part_points=10, sample_points=1500,
    )  # fmt: skip
    d = ph.hull_depth(X, ph._hull(X))
    labels = ph._best_partition(X, d, ph._equivalent_radius(ph._hull(X).volume), rule)
    assert labels is not None
    agree = max(np.mean(labels == truth), np.mean(labels != truth))
    assert agree > 0.98
    monkeypatch.setattr(ph, "KNN_NEIGHBOURS", (10,))
    assert ph._best_partition(X, d, ph._equivalent_radius(ph._hull(X).volume), rule) is None


def test_a_chain_of_three_is_not_cut_through_the_middle_fruit() -> None:
    r = 0.022
    centres = [(-2 * r, 0.0, 0.5), (0.0, 0.0, 0.5), (2 * r, 0.0, 0.5)]
    pts = np.vstack([_ellipsoid_shell(1200, (r, r, r), c, seed=20 + i) for i, c in enumerate(centres)])
    res = phenotype(pts)
    assert res.count == 3
    assert sorted(round(f.centroid[0] / r) for f in res.fruits) == [-2, 0, 2]


def test_a_fruit_with_a_leaf_fragment_is_not_cut_into_pieces() -> None:
    rng = np.random.default_rng(30)
    fruit = _ellipsoid_shell(3000, (0.04, 0.04, 0.045), (0.0, 0.0, 0.6), seed=31)
    # a flat 6 x 5 cm leaf patch touching the fruit's side, mislabelled as fruit
    leaf = np.c_[rng.uniform(0.035, 0.095, 800), rng.uniform(-0.025, 0.025, 800), rng.normal(0.6, 0.001, 800)]
    res = phenotype(np.vstack([fruit, leaf]))
    assert res.count == 1
    assert res.fruits[0].num_points == 3800


def test_solid_clouds_and_separate_fruits_are_left_alone() -> None:
    rng = np.random.default_rng(40)
    blob = rng.normal([0.0, 0.0, 0.5], 0.012, (1500, 3))  # points filling a volume
    apart = [_ellipsoid_shell(1500, (0.03, 0.03, 0.03), (0.3 * i, 0.5, 0.5), seed=41 + i) for i in range(3)]
    res = phenotype(np.vstack([blob, *apart]))
    assert res.count == 4
    assert sorted(f.num_points for f in res.fruits) == [1500] * 4


def test_the_switch_gives_the_plain_dbscan_clusters() -> None:
    axes = (0.04, 0.04, 0.045)
    pts = np.vstack(
        [
            _ellipsoid_shell(2000, axes, (-0.04, 0, 0.6), seed=50),
            _ellipsoid_shell(2000, axes, (0.04, 0, 0.6), seed=51),
        ]
    )
    plain = phenotype(pts, PLAIN)
    assert plain.count == 1 and plain.fruits[0].num_points == 4000
    assert phenotype(pts).count == 2


def test_hull_depth_is_zero_on_the_hull_and_positive_inside() -> None:
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    pts = np.vstack([cube, [[0.5, 0.5, 0.5], [0.1, 0.5, 0.5]]])
    d = hull_depth(pts, hull_of(pts))
    assert np.allclose(d[:8], 0.0) and d[8] == pytest.approx(0.5) and d[9] == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("split_max_parts", 1),
        ("split_concavity", 0.0),
        ("split_min_part_fraction", 1.0),
        ("split_neck_contrast", 0.5),
    ],
)
def test_bad_split_settings_are_rejected_by_name(field: str, value: float) -> None:
    with pytest.raises(PydanticValidationError, match=field):
        PhenotypingConfig(**{field: value})
