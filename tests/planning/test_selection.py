"""Gain normalisation, top-K, informative voxels and full planning steps on a simulated row."""

from __future__ import annotations

import logging

import numpy as np

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass, Viewpoint
from octosplat.planning.selection import informative_voxels, normalise_per_category, top_k
from octosplat.plugins import get_registry


def _vp(kind: str, gain: float = 0.0) -> Viewpoint:
    return Viewpoint(np.eye(4), kind=kind, gain=gain)


def test_gains_are_normalised_per_category(caplog):
    vps = [_vp("exploration"), _vp("bootstrap"), _vp("exploitation"), _vp("exploitation"), _vp("exploration")]
    raw = np.array([10.0, 40.0, 0.5, 0.25, np.nan])
    with caplog.at_level(logging.WARNING):
        g = normalise_per_category(vps, raw)
    np.testing.assert_allclose(g, [0.25, 1.0, 1.0, 0.5, 0.0])
    assert "non-finite or negative" in caplog.text
    np.testing.assert_allclose(normalise_per_category(vps[:2], np.array([-1.0, 0.0])), [0.0, 0.0])


def test_top_k_keeps_the_best_in_order():
    vps = [_vp("exploration", g) for g in (0.2, 0.9, 0.5, 0.9, 0.1)]
    best = top_k(vps, 3)
    assert best == [vps[1], vps[3], vps[2]]
    assert top_k(vps, 10) == [vps[1], vps[3], vps[2], vps[0], vps[4]]


def _map(resolution: float = 0.05):
    cls = get_registry().get("occupancy", "semantic_voxels")
    return cls(cls.Config(resolution=resolution))


def test_informative_voxels_see_unknown_space_only():
    occ = _map()
    K = CameraIntrinsics.from_fov(64, 48, 60.0)
    T = look_at(np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.5]))
    depth = np.full((48, 64), 0.6, np.float32)
    labels = np.full((48, 64), int(SemanticClass.LEAF), np.int64)
    occ.integrate(
        Frame(
            np.zeros((48, 64, 3), np.uint8),
            depth,
            K,
            T,
            labels=labels,
            confidence=np.ones((48, 64), np.float32),
        )
    )
    seen = Viewpoint(T)  # looks through carved free space at the wall
    away = Viewpoint(look_at(np.array([0.0, 0.0, 0.5]), np.array([-1.0, 0.0, 0.5])))  # into the unknown
    v_seen, v_away = informative_voxels(occ, [seen, away], K)
    assert len(v_away) > 5 * max(len(v_seen), 1)
    assert len(np.intersect1d(v_seen, v_away)) <= 2  # different space (the camera's own voxel at most)
    assert informative_voxels(occ, [], K) == []
