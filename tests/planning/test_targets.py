"""Fruit targets: DBSCAN over converged fruit Gaussians, pooling, bad rows, occupancy-only path."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.planning.targets import (
    TargetConfig,
    cluster_targets,
    targets_from_gaussians,
    targets_from_occupancy,
)


def _blob(rng, centre, n, radius=0.03):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(centre) + radius * d * rng.uniform(0.7, 1.0, (n, 1))


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    a, b = _blob(rng, [0.5, 0.0, 0.6], 800), _blob(rng, [0.5, 0.2, 0.4], 600)
    leaves = rng.uniform([0.3, -0.3, 0.2], [0.7, 0.3, 0.9], (3000, 3))
    noise = rng.uniform([0.3, -0.3, 0.2], [0.7, 0.3, 0.9], (40, 3))  # scattered fruit-labelled specks
    pts = np.vstack([a, b, leaves, noise])
    probs = np.zeros((len(pts), 3))
    probs[:, 1] = 0.9
    probs[:, [0, 2]] = 0.05
    probs[len(a) + len(b) : len(a) + len(b) + len(leaves)] = [0.1, 0.1, 0.8]
    return pts, probs, a, b


def test_two_fruits_become_two_targets():
    pts, probs, a, b = _scene()
    targets = targets_from_gaussians(pts, probs)
    assert len(targets) == 2
    t0, t1 = targets  # largest first
    np.testing.assert_allclose(t0.centroid, a.mean(axis=0), atol=2e-3)
    np.testing.assert_allclose(t1.centroid, b.mean(axis=0), atol=2e-3)
    assert t0.num_points == pytest.approx(len(a), abs=5)
    np.testing.assert_allclose(t0.extent, a.max(axis=0) - a.min(axis=0), atol=5e-3)
    assert t0.kind == "fruit"


def test_unconverged_fruit_is_not_a_target():
    pts, probs, a, _ = _scene()
    probs[: len(a)] = [0.3, 0.45, 0.25]  # likeliest fruit but below the threshold
    assert len(targets_from_gaussians(pts, probs)) == 1
    probs[: len(a)] = [0.1, 0.45, 0.45]
    assert len(targets_from_gaussians(pts, probs, min_probability=0.4)) == 2
    probs[: len(a)] = [0.0, 0.45, 0.55]  # above the threshold but leaf is likelier
    assert len(targets_from_gaussians(pts, probs, min_probability=0.4)) == 1


def test_pooling_keeps_the_clusters_of_raw_dbscan():
    pts, probs, _, _ = _scene(1)
    pooled = targets_from_gaussians(pts, probs)
    raw = targets_from_gaussians(pts, probs, TargetConfig(pool=0.0))
    assert len(pooled) == len(raw)
    for p, r in zip(pooled, raw):
        np.testing.assert_allclose(p.centroid, r.centroid, atol=3e-3)
        assert abs(p.num_points - r.num_points) <= 0.02 * r.num_points


def test_scores_are_normalised_and_bad_rows_ignored(caplog):
    pts, probs, a, b = _scene()
    scores = probs * 7.0
    scores[:5] = np.nan
    scores[5:10] = -1.0
    pts = pts.copy()
    pts[10] = np.inf
    with caplog.at_level(logging.WARNING):
        targets = targets_from_gaussians(pts, scores)
    assert len(targets) == 2
    assert "ignored 11" in caplog.text


def test_shape_errors_name_the_field():
    with pytest.raises(ValidationError, match="targets.points"):
        targets_from_gaussians(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValidationError, match="targets.class_probs"):
        targets_from_gaussians(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValidationError, match="targets.fruit_class"):
        targets_from_gaussians(np.zeros((4, 3)), np.zeros((4, 1)))


def test_empty_input_gives_no_targets():
    assert targets_from_gaussians(np.zeros((0, 3)), np.zeros((0, 3))) == []
    assert cluster_targets(np.zeros((0, 3)), 0.02, 10) == []


def test_occupancy_only_targets_from_fruit_voxels():
    from octosplat.core.geometry import look_at
    from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass
    from octosplat.plugins import get_registry

    cls = get_registry().get("occupancy", "semantic_voxels")
    occ = cls(cls.Config(resolution=0.02))
    K = CameraIntrinsics.from_fov(64, 48, 60.0)
    T = look_at(np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.5]))
    depth = np.full((48, 64), 0.6, np.float32)  # a wall 0.6 m ahead ...
    labels = np.full((48, 64), int(SemanticClass.LEAF), np.int64)
    labels[8:20, 6:18] = int(SemanticClass.FRUIT)  # ... with two fruit patches on it
    labels[28:42, 40:56] = int(SemanticClass.FRUIT)
    frame = Frame(
        np.zeros((48, 64, 3), np.uint8), depth, K, T, labels=labels, confidence=np.ones((48, 64), np.float32)
    )
    for _ in range(3):
        occ.integrate(frame)
    targets = targets_from_occupancy(occ)
    assert len(targets) == 2
    fruit_pts = frame.backproject(labels == int(SemanticClass.FRUIT))
    left = fruit_pts[fruit_pts[:, 1] > 0]  # image left is world +y here
    assert any(np.linalg.norm(t.centroid - left.mean(axis=0)) < 0.03 for t in targets)
    assert all(t.num_points >= TargetConfig().occupancy_min_samples for t in targets)
