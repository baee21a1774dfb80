"""Gain normalisation, top-K, informative voxels and full planning steps on a simulated row."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass, Target, Viewpoint
from octosplat.planning.filtering import CollisionChecker
from octosplat.planning.sampling import SamplerConfig
from octosplat.planning.selection import STAGES, informative_voxels, normalise_per_category, plan_step, top_k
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


# ----------------------------------------------------------------------------- full planning steps

HOME = np.array([0.0, 0.0, np.pi / 2, 0.0, np.pi / 2, 0.0])  # arm raised, camera looking down


PLANNERS = [
    pytest.param("graph", {}, id="graph"),
    pytest.param("greedy", {}, id="greedy"),
    pytest.param("greedy", {"k_exec": 3}, id="greedy-chained"),
    pytest.param("nearest_tour", {}, id="third-party"),
]


def _planner(registry=None, name: str = "graph", **options):
    cls = (registry or get_registry()).get("planner", name)
    return cls(cls.Config(**options))


def _current(table, T_base, q=HOME) -> Viewpoint:
    return Viewpoint(
        table.model.camera_pose_world(q, T_base)[0], kind="current", joints=q, T_world_base=T_base
    )


def _check_executable(result, table, occupancy, T_base, current, most=4):
    arm = table.model
    assert 0 < len(result.viewpoints) <= most
    for vp in result.viewpoints:
        assert arm.within_limits(vp.joints).all()
        np.testing.assert_allclose(arm.camera_pose_world(vp.joints, T_base)[0], vp.T_world_cam, atol=1e-9)
        np.testing.assert_array_equal(vp.T_world_base, T_base)
        assert vp.kind in ("exploitation", "exploration", "bootstrap")
    checker = CollisionChecker(occupancy, arm, T_base, current.joints, SamplerConfig().collision)
    q = np.stack([vp.joints for vp in result.viewpoints])
    assert not checker.segments_collide(current.joints, q[:1]).any()  # the first motion is free
    if len(q) > 1:
        assert not checker.segments_collide(q[:-1], q[1:]).any()  # and so is every next one
    c = result.counts
    assert c["sampled"] >= c["reachable"] >= c["collision_free"] >= c["top_k"] >= c["executed"]
    assert c["executed"] == len(result.viewpoints) and c["cut"] == 0
    assert set(STAGES) <= set(result.timings) and result.timings["total"] > 0
    assert all(result.timings[s] > 0 for s in STAGES)


@pytest.mark.parametrize(("name", "options"), PLANNERS)
def test_planning_steps_on_a_simulated_row(world, registry, name, options):
    scene, table, targets, gains = world
    T_base = scene.base_waypoints()[0]
    occupancy = _map()
    current = _current(table, T_base)
    K = CameraIntrinsics.from_fov(160, 120, 69.4)
    planner = _planner(registry, name, **options)
    most = {"graph": 4, "greedy": options.get("k_exec", 1), "nearest_tour": 4}[name]
    kinds, blocked = [], 0
    while len(kinds) < 6:
        result = plan_step(occupancy, table, planner, gains, current, T_base, SamplerConfig(), targets, K)
        _check_executable(result, table, occupancy, T_base, current, most)
        # the map blocks some motions between the candidates the planner chose from
        checker = CollisionChecker(occupancy, table.model, T_base, current.joints, SamplerConfig().collision)
        q = np.stack([vp.joints for vp in result.candidates])
        i, j = np.triu_indices(len(q), 1)
        blocked += int(checker.segments_collide(q[i], q[j]).sum())
        assert all(0.0 <= vp.gain <= 1.0 for vp in result.candidates)
        assert all(any(vp is c for c in result.candidates) for vp in result.viewpoints)
        for vp in result.viewpoints:
            frame = scene.observe(K, vp.T_world_cam)
            gt = frame.ground_truth
            occupancy.integrate(frame.with_segmentation(gt.labels, np.ones(gt.labels.shape, np.float32)))
            kinds.append(vp.kind)
        current = Viewpoint(vp.T_world_cam, kind="current", joints=vp.joints, T_world_base=T_base)
    assert len(occupancy.occupied_points(int(SemanticClass.FRUIT))) > 0
    assert "exploitation" in kinds
    assert blocked > 0


def test_union_utility_plans_too(world):
    scene, table, targets, gains = world
    T_base = scene.base_waypoints()[0]
    occupancy = _map()
    current = _current(table, T_base)
    result = plan_step(
        occupancy, table, _planner(utility="union"), gains, current, T_base, SamplerConfig(), targets
    )
    _check_executable(result, table, occupancy, T_base, current)


def test_unreachable_target_is_reported_and_skipped(world, caplog):
    scene, table, targets, gains = world
    T_base = scene.base_waypoints()[0]
    far = Target(centroid=T_base[:3, 3] + np.array([0.0, 0.0, 3.0]))
    with caplog.at_level(logging.INFO, logger="octosplat.planning"):
        result = plan_step(
            _map(), table, _planner(), gains, _current(table, T_base), T_base, SamplerConfig(), [far]
        )
    assert "outside the arm's workspace" in caplog.text
    assert all(vp.kind != "exploitation" for vp in result.candidates)


def test_near_duplicate_viewpoints_are_merged():
    from octosplat.planning.selection import merge_near_duplicates

    def at(x, yaw_deg=0.0, kind="exploration", target=None):
        a = np.deg2rad(yaw_deg)
        return Viewpoint(
            look_at(np.array([x, 0.0, 0.5]), np.array([x + np.cos(a), np.sin(a), 0.5])), kind, target
        )

    vps = [
        at(0.0),
        at(0.01),
        at(0.02, 30.0),
        at(0.2),
        at(0.0, kind="bootstrap"),
        at(0.0, kind="exploitation", target=1),
    ]
    vps.append(at(0.005, kind="exploitation", target=2))
    errors = np.array([0.05, 0.0, 0.01, 0.01, 0.02, 0.0, 0.0])
    kept = merge_near_duplicates(vps, errors, 0.03, 10.0)
    # 0 and 4 merge into 1 (smaller error; bootstrap is exploration too); 2 turns away; 3 is far;
    # the exploitation views look at different targets
    assert [next(i for i, v in enumerate(vps) if v is k) for k in kept] == [1, 2, 3, 5, 6]
    assert len(merge_near_duplicates(vps, errors, 0.0, 0.0)) == 6  # only the identical poses (0, 4)
