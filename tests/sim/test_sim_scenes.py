"""Simulated scenes: determinism by (row, replica, seed), frames, waypoints, novel views, truth."""

from __future__ import annotations

import logging

import numpy as np
import pydantic
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import SemanticClass, check_rigid
from octosplat.plugins import get_registry
from octosplat.sim import layouts
from octosplat.sim.meshing import closed_volume
from octosplat.sim.scenes import GreenhouseScene, default_intrinsics


def _side_view(scene, x=None):
    prior = scene.row_prior()
    x = float(0.5 * (prior.start[0] + prior.end[0])) if x is None else x
    return look_at([x, -0.55, 0.7], [x, 0.0, 0.55])


def test_scenes_are_registered_through_entry_points() -> None:
    reg = get_registry()
    for name in ("greenhouse", "lab", "greenhouse_pots"):
        cls = reg.get("scene", name)
        assert cls.Config().type == name
    assert reg.get("executor", "sim").name == "sim"


def test_same_row_replica_seed_gives_the_same_frames(pepper_row, small_camera) -> None:
    again = GreenhouseScene.create(row=1, replica=1, seed=0)
    T = _side_view(pepper_row)
    pepper_row.reset()
    a, b = pepper_row.observe(small_camera, T), again.observe(small_camera, T)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.ground_truth.instances, b.ground_truth.instances)
    c = pepper_row.observe(small_camera, T)  # the next frame draws new noise
    assert not np.array_equal(a.depth, c.depth)
    assert np.array_equal(a.ground_truth.depth, c.ground_truth.depth)


def test_replicas_turn_the_same_plants(pepper_row, small_camera) -> None:
    other = GreenhouseScene.create(row=1, replica=2, seed=0)
    ta, tb = pepper_row.ground_truth(), other.ground_truth()
    # the same plants: the same fruits (count, volumes), in other places
    assert ta.count == tb.count
    assert np.allclose(np.sort(ta.volumes), np.sort(tb.volumes), rtol=1e-9)
    assert not np.allclose(np.sort(ta.centroids[:, 1]), np.sort(tb.centroids[:, 1]))
    seeded = GreenhouseScene.create(row=1, replica=1, seed=1, neighbour_rows=False)
    assert not np.allclose(np.sort(seeded.ground_truth().volumes)[:3], np.sort(ta.volumes)[:3])


def test_rows_carry_their_crop() -> None:
    assert [layouts.ROW_VARIANTS[r] for r in range(1, 7)].count("tomato") == 2
    assert layouts.ROW_VARIANTS[5] == layouts.ROW_VARIANTS[6] == "tomato"
    assert set(layouts.ROW_PLANTS.values()) <= {4, 5}


def test_frame_has_fruit_leaf_and_background_in_plausible_shares(
    pepper_row, tomato_row, small_camera
) -> None:
    for scene in (pepper_row, tomato_row):
        shares = np.zeros(3)
        for x in (0.25, 0.75, 1.25):
            f = scene.observe(small_camera, _side_view(scene, x))
            assert f.labels is None and f.confidence is None  # a segmenter fills them in
            gt = f.ground_truth
            shares += [np.mean(gt.labels == c) for c in range(3)]
        shares /= 3
        bg, fruit, leaf = shares
        assert 0.005 < fruit < 0.35
        assert 0.05 < leaf < 0.7
        assert bg > 0.2


def test_frame_contract(pepper_row, small_camera) -> None:
    T = _side_view(pepper_row)
    f = pepper_row.observe(small_camera, T)
    assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (120, 160) and f.depth.dtype == np.float32
    assert np.all(np.isfinite(f.depth)) and f.depth.min() >= 0
    assert np.array_equal(f.T_world_cam, T) and f.intrinsics == small_camera
    gt = f.ground_truth
    assert gt.instances.min() >= -1 and set(np.unique(gt.labels)) <= {0, 1, 2}
    assert np.all((gt.depth > 0) == (gt.instances >= 0))
    # the noisy depth stays near the exact depth where both exist (flying pixels aside)
    both = (f.depth > 0) & (gt.depth > 0)
    assert np.median(np.abs(f.depth[both] - gt.depth[both])) < 0.005
    assert 0.3 < np.mean(f.depth > 0) <= np.mean(gt.depth > 0)


def test_exact_view_has_no_noise_and_does_not_advance(pepper_row, small_camera) -> None:
    n = pepper_row.frames_observed
    f = pepper_row.observe_exact(small_camera, _side_view(pepper_row))
    assert pepper_row.frames_observed == n and f.frame_id == -1
    assert np.array_equal(f.depth, f.ground_truth.depth)


def test_bad_input_is_rejected_naming_the_field(pepper_row, small_camera) -> None:
    for field, value in (("row", 7), ("row", 0), ("replica", 6), ("replica", 0)):
        with pytest.raises(pydantic.ValidationError, match=field):
            GreenhouseScene.Config(**{field: value})
    with pytest.raises(pydantic.ValidationError, match="rowz"):
        GreenhouseScene.Config(rowz=1)
    with pytest.raises(ValidationError, match="intrinsics.width"):
        default_intrinsics(0, 480)
    with pytest.raises(ValidationError, match="T_world_cam"):
        pepper_row.observe(small_camera, np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    with pytest.raises(ValidationError, match="T_world_cam"):
        pepper_row.observe(small_camera, np.full((4, 4), np.nan))
    with pytest.raises(ValidationError, match="n"):
        pepper_row.novel_view_poses(-1)


def test_looking_at_nothing_gives_an_empty_frame_and_a_warning(pepper_row, small_camera, caplog) -> None:
    up = look_at([0.5, -0.6, 1.5], [0.5, -0.6, 5.0])  # straight up at the sky
    with caplog.at_level(logging.WARNING):
        f = pepper_row.observe(small_camera, up)
    assert not f.valid_depth_mask().any()
    assert "sees no surface" in caplog.text


def test_base_waypoints_go_up_one_side_and_back_the_other(pepper_row) -> None:
    wps = pepper_row.base_waypoints()
    assert len(wps) == 6
    for T in wps:
        check_rigid(T, "waypoint")
        assert np.isclose(T[2, 3], pepper_row.config.base_height)
        # base y (left) points at the row's centre line
        assert np.sign(T[1, 1]) == -np.sign(T[1, 3])
    ys = np.array([T[1, 3] for T in wps])
    xs = np.array([T[0, 3] for T in wps])
    assert np.all(ys[:3] < 0) and np.all(ys[3:] > 0)
    assert np.all(np.diff(xs[:3]) > 0) and np.all(np.diff(xs[3:]) < 0)
    assert np.allclose(np.abs(ys), pepper_row.config.waypoint_offset)


def test_novel_views_aim_at_fruit_from_30_to_50_cm(pepper_row) -> None:
    poses = pepper_row.novel_view_poses(10, seed=3)
    assert len(poses) == 10
    truth = pepper_row.ground_truth()
    centres = np.stack([truth.centroids[truth.clusters == c].mean(axis=0) for c in np.unique(truth.clusters)])
    clear = pepper_row.renderer.raycasting_scene.compute_distance(
        np.array([T[:3, 3] for T in poses], np.float32)
    ).numpy()
    assert np.all(clear >= 0.05)
    for T in poses:
        check_rigid(T, "novel view")
        # the optical axis passes through a cluster centre 0.3-0.5 m ahead
        rel = centres - T[:3, 3]
        along = rel @ T[:3, 2]
        off = np.linalg.norm(rel - along[:, None] * T[:3, 2], axis=1)
        k = np.argmin(off)
        assert off[k] < 1e-6 and 0.3 - 1e-6 <= along[k] <= 0.5 + 1e-6
    again = pepper_row.novel_view_poses(10, seed=3)
    other = pepper_row.novel_view_poses(10, seed=4)
    assert all(np.array_equal(a, b) for a, b in zip(poses, again))
    assert not np.allclose(poses[0], other[0])


def test_fruit_ground_truth(tomato_row) -> None:
    truth = tomato_row.ground_truth()
    assert truth.count == len(truth.volumes) == len(truth.centroids) > 10
    # volumes come from the closed meshes; surface points cover them at >= 1 per (2 mm)^2
    assert np.all(truth.volumes > 1e-6)
    assert len(truth.points) >= truth.areas.sum() / 0.002**2
    assert np.array_equal(np.unique(truth.point_fruit), np.arange(truth.count))
    dist = tomato_row.renderer.raycasting_scene.compute_distance(
        truth.points[::50].astype(np.float32)
    ).numpy()
    assert dist.max() < 1e-4  # every sample lies on a surface
    # each fruit's points sit around its centroid
    for i in range(truth.count):
        spread = np.linalg.norm(truth.points[truth.point_fruit == i] - truth.centroids[i], axis=1)
        assert 0.01 < spread.mean() < 0.04
    # tomatoes hang in clusters: fewer clusters than fruits
    assert len(np.unique(truth.clusters)) < truth.count / 2
    # instance ids point at fruit pixels in the rendered frames
    assert np.all(tomato_row.mesh.instance_class[truth.instance_ids] == int(SemanticClass.FRUIT))


def test_fruit_volume_matches_mesh_volume(tomato_row) -> None:
    truth = tomato_row.ground_truth()
    world = tomato_row.layout.world
    groups = [e.group for e in world.entries if e.group.kind == "fruit" and e.mapped]
    vols = [closed_volume(m) for g in groups for m in g.object_meshes()]
    assert np.allclose(sorted(vols), sorted(truth.volumes))


def test_sway_moves_plants_between_frames(small_camera) -> None:
    scene = GreenhouseScene.create(
        row=2, neighbour_rows=False, sway={"amplitude": 0.03}, depth_noise={"enabled": False}, rgb_noise=0.0
    )
    T = _side_view(scene)
    a, b = scene.observe(small_camera, T), scene.observe(small_camera, T)
    moved = a.ground_truth.instances != b.ground_truth.instances
    assert 0.001 < moved.mean() < 0.3
    rest = scene.observe_exact(small_camera, T)
    scene.reset()
    first = scene.observe(small_camera, T)
    assert np.array_equal(first.ground_truth.instances, a.ground_truth.instances)  # deterministic clock
    assert rest.ground_truth.instances.shape == a.ground_truth.instances.shape


def test_pose_error_renders_elsewhere_but_reports_the_command(small_camera) -> None:
    scene = GreenhouseScene.create(
        row=2,
        neighbour_rows=False,
        pose_error={"translation_std": 0.01, "rotation_std_deg": 1.0},
        depth_noise={"enabled": False},
    )
    T = _side_view(scene)
    f = scene.observe(small_camera, T)
    true = f.extras["T_world_cam_true"]
    assert np.array_equal(f.T_world_cam, T)
    assert 1e-4 < np.linalg.norm(true[:3, 3] - T[:3, 3]) < 0.1
    exact = scene.observe_exact(small_camera, T)
    assert not np.array_equal(exact.ground_truth.instances, f.ground_truth.instances)
