"""A greenhouse of several crop rows in one world: placement, per-row truth, waypoints and novel
views, and the one-row world unchanged."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.interfaces import GroundTruthScene, MultiRowScene
from octosplat.sim import layouts
from octosplat.sim.scenes import GreenhouseScene

ROWS = [1, 5]


@pytest.fixture(scope="module")
def two_rows():
    """Rows 1 (bell pepper) and 5 (tomato) side by side, without background rows (faster)."""
    return GreenhouseScene.create(rows=ROWS, replica=1, seed=0, neighbour_rows=False)


def _same_mesh(a, b) -> None:
    for name in ("vertices", "triangles", "tri_instance", "vertex_albedo", "instance_class", "vertex_plant"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def _same_truth(a, b) -> None:
    for name in ("instance_ids", "volumes", "centroids", "clusters", "plants", "points", "point_fruit"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_the_one_row_world_is_the_world_it_was(pepper_row, tomato_row) -> None:
    # sizes and fruit of the single-row worlds as they were before rows could stand side by side
    truth = pepper_row.ground_truth()
    assert (len(pepper_row.mesh.triangles), pepper_row.mesh.num_instances) == (69964, 2392)
    assert (truth.count, len(truth.points)) == (26, 123060)
    assert float(truth.volumes.sum()) == pytest.approx(0.006072830042621592, rel=1e-9)
    truth = tomato_row.ground_truth()
    assert (len(tomato_row.mesh.triangles), tomato_row.mesh.num_instances) == (67626, 444)
    assert (truth.count, len(truth.points), len(np.unique(truth.clusters))) == (100, 164732, 20)
    assert float(truth.volumes.sum()) == pytest.approx(0.004947122167029579, rel=1e-9)


def test_a_list_of_one_row_gives_the_single_row_scene(pepper_row, small_camera) -> None:
    listed = GreenhouseScene.create(rows=[1], replica=1, seed=0)
    _same_mesh(listed.mesh, pepper_row.mesh)
    assert listed.row_ids() == pepper_row.row_ids() == [1]
    _same_truth(listed.ground_truth(1), pepper_row.ground_truth())
    assert listed.ground_truth(1) is listed.ground_truth()
    assert all(np.array_equal(a, b) for a, b in zip(listed.base_waypoints(1), pepper_row.base_waypoints()))
    view = listed.row_scene(1)
    poses = view.novel_view_poses(3, seed=2)
    assert all(np.array_equal(a, b) for a, b in zip(poses, pepper_row.novel_view_poses(3, seed=2)))
    pepper_row.reset()
    T = look_at([0.75, -0.55, 0.7], [0.75, 0.0, 0.55])
    a, b = view.observe(small_camera, T), pepper_row.observe(small_camera, T)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)


def test_rows_stand_row_spacing_apart_with_their_own_plants(two_rows) -> None:
    spacing = two_rows.config.row_spacing
    assert two_rows.row_ids() == ROWS
    for i, row in enumerate(ROWS):
        prior = two_rows.row_prior(row)
        assert prior.start[1] == prior.end[1] == pytest.approx(i * spacing)
        assert prior.end[0] == pytest.approx((layouts.ROW_PLANTS[row] - 1) * 0.5)
        truth = two_rows.ground_truth(row)
        assert truth.count > 0 and np.all(np.abs(truth.centroids[:, 1] - i * spacing) < 0.5)
        assert np.all(two_rows.mesh.instance_class[truth.instance_ids] == 1)  # fruit instances
    # a row's plants are the ones it has alone: the same fruit volumes
    alone = GreenhouseScene.create(row=5, replica=1, seed=0, neighbour_rows=False)
    assert np.allclose(np.sort(two_rows.ground_truth(5).volumes), np.sort(alone.ground_truth().volumes))
    assert not np.allclose(two_rows.ground_truth(5).centroids[:, 1], alone.ground_truth().centroids[:, 1])


def test_the_whole_truth_joins_the_rows(two_rows) -> None:
    parts = [two_rows.ground_truth(r) for r in ROWS]
    total = two_rows.ground_truth()
    assert total is two_rows.ground_truth()
    assert total.count == sum(p.count for p in parts)
    assert len(total.points) == sum(len(p.points) for p in parts)
    assert np.array_equal(total.volumes, np.concatenate([p.volumes for p in parts]))
    assert len(np.unique(total.clusters)) == sum(len(np.unique(p.clusters)) for p in parts)
    assert np.array_equal(np.unique(total.point_fruit), np.arange(total.count))
    assert len(set(parts[0].instance_ids) & set(parts[1].instance_ids)) == 0


def test_waypoints_go_row_after_row_from_each_rows_prior(two_rows) -> None:
    offset = two_rows.config.waypoint_offset
    every = two_rows.base_waypoints()
    assert len(every) == 6 * len(ROWS)
    for i, row in enumerate(ROWS):
        own = two_rows.base_waypoints(row)
        assert all(np.array_equal(a, b) for a, b in zip(own, every[6 * i : 6 * i + 6]))
        y_row = two_rows.row_prior(row).start[1]
        ys = np.array([T[1, 3] for T in own])
        assert np.allclose(ys[:3], y_row - offset) and np.allclose(ys[3:], y_row + offset)
        assert np.all(np.sign(np.array([T[1, 1] for T in own])) == -np.sign(ys - y_row))


def test_a_rows_scene_has_that_rows_truth_and_novel_views(two_rows, small_camera) -> None:
    assert isinstance(two_rows, MultiRowScene)
    view = two_rows.row_scene(5)
    assert isinstance(view, GroundTruthScene)
    assert view.ground_truth() is two_rows.ground_truth(5)
    truth = view.ground_truth()
    centres = np.stack([truth.centroids[truth.clusters == c].mean(axis=0) for c in np.unique(truth.clusters)])
    poses = view.novel_view_poses(4, seed=1)
    assert len(poses) == 4
    for T in poses:
        rel = centres - T[:3, 3]
        along = rel @ T[:3, 2]
        off = np.linalg.norm(rel - along[:, None] * T[:3, 2], axis=1)
        assert off.min() < 1e-6  # aimed at one of row 5's clusters
    n = two_rows.frames_observed
    view.observe(small_camera, poses[0])
    assert two_rows.frames_observed == n + 1 and view.state_dict() == {}  # one clock, the scene's


def test_bad_rows_are_rejected_naming_the_field_and_value(two_rows) -> None:
    with pytest.raises(pydantic.ValidationError, match=r"rows[\s\S]*row 7 is not a greenhouse row"):
        GreenhouseScene.Config(rows=[1, 7])
    with pytest.raises(pydantic.ValidationError, match=r"rows[\s\S]*row 2 is listed more than once"):
        GreenhouseScene.Config(rows=[2, 3, 2])
    with pytest.raises(pydantic.ValidationError, match="rows"):
        GreenhouseScene.Config(rows=[])
    with pytest.raises(ValidationError, match="row"):
        two_rows.row_scene(3)
    with pytest.raises(ValidationError, match="row"):
        two_rows.ground_truth(2)
