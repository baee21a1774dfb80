"""FK table: projection onto reachable poses, joint limits, stored poses, caching, general joint 1."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from octosplat.robot.config import PACKAGED_URDF, RobotConfig
from octosplat.robot.model import ArmModel
from octosplat.robot.reachability import ReachabilityTable, cache_key, cache_path

SMALL = [12, 11, 11, 8, 9]


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel(RobotConfig(grid=SMALL))


@pytest.fixture(scope="module")
def table(arm) -> ReachabilityTable:
    return ReachabilityTable.build(arm)


def _reachable_poses(arm: ArmModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.lower, arm.upper, (4 * n, 6))
    q[:, [0, 3, 5]] = rng.uniform(-np.pi, np.pi, (4 * n, 3))
    q = q[arm.self_collision_free(arm.frame_poses(q))][:n]
    return q, arm.camera_pose(q)


def test_table_covers_the_grid_and_the_reach(table):
    assert table.evaluated == int(np.prod(SMALL))
    assert 0 < len(table) < table.evaluated  # the self-collision rule removes some poses
    # the flange can be 0.506 m from the shoulder (research notes 7.2); a coarse grid gets close
    assert 0.45 < table.reach <= 0.5064


def test_projected_poses_are_within_limits_and_match_fk_and_the_table(arm, table):
    _, T = _reachable_poses(arm, 200, seed=3)
    pr = table.project(T, current=np.zeros(6))
    assert pr.ok.mean() > 0.9  # a coarse grid misses a few poses near the joint limits
    assert arm.within_limits(pr.joints).all()
    np.testing.assert_allclose(arm.camera_pose(pr.joints), pr.T_arm_cam, atol=1e-12)
    pos, axis = table.poses(pr.table_index)
    q_stored = table.joints(pr.table_index)
    np.testing.assert_allclose(q_stored[:, :5], pr.joints[:, :5])
    cam = arm.camera_pose(q_stored)
    np.testing.assert_allclose(pos, arm.axis_point(cam), atol=1e-5)
    np.testing.assert_allclose(pos, cam[:, :3, 3], atol=1e-5)  # this camera sits on the joint-6 axis
    np.testing.assert_allclose(axis, cam[:, :3, 2], atol=1e-5)
    np.testing.assert_allclose(pr.T_arm_cam[:, :3, 2], axis, atol=1e-5)  # joint 6 keeps the axis
    assert arm.self_collision_free(arm.frame_poses(pr.joints)).all()


def test_grid_poses_project_onto_themselves(arm, table):
    rows = np.random.default_rng(4).choice(len(table.valid.ravel()), 4000, replace=False)
    rows = rows[table.valid.ravel()[rows]][:100]
    q = table.joints(rows)
    q[:, 5] = np.random.default_rng(5).uniform(-np.pi, np.pi, len(q))
    T = arm.camera_pose(q)
    pr = table.project(T)
    assert np.max(pr.position_error) < 1e-5
    assert np.max(pr.angle_error) < 1e-3
    np.testing.assert_allclose(pr.T_arm_cam[:, :3, :3], T[:, :3, :3], atol=1e-5)  # roll matched too


def test_nearest_pose_beats_every_other_table_pose(arm, table):
    _, T = _reachable_poses(arm, 20, seed=6)
    T[:, :3, 3] += np.random.default_rng(7).normal(0.0, 0.02, (len(T), 3))
    pr = table.project(T)
    w = arm.config.direction_weight
    rows = np.flatnonzero(table.valid.ravel())
    pos, axis = table.poses(rows)
    for i in range(len(T)):
        d = np.hypot(
            np.linalg.norm(pos - T[i, :3, 3], axis=1), w * np.linalg.norm(axis - T[i, :3, 2], axis=1)
        )
        p_i, a_i = table.poses(pr.table_index[i : i + 1])
        mine = np.hypot(np.linalg.norm(p_i - T[i, :3, 3]), w * np.linalg.norm(a_i - T[i, :3, 2]))
        assert mine <= d.min() + 1e-6


def test_joint_motion_breaks_ties_towards_the_current_configuration(arm, table):
    _, T = _reachable_poses(arm, 50, seed=8)
    start = np.array([0.5, 0.3, 1.5, 0.0, 0.5, 0.0])
    near = table.project(T, current=start)
    plain = table.project(T)
    motion = lambda pr: np.linalg.norm(pr.joints[:, :5] - start[:5], axis=1).sum()  # noqa: E731
    assert motion(near) <= motion(plain)


def test_roll_keeps_the_image_upright(arm, table):
    from octosplat.core.geometry import look_at

    # a camera in front of the arm looking horizontally forward, image up = world up
    T = look_at(np.array([0.3, 0.0, 0.35]), np.array([1.0, 0.0, 0.35]))[None]
    pr = table.project(T)
    assert pr.ok.all()
    image_up = -pr.T_arm_cam[0, :3, 1]
    assert image_up[2] > np.cos(np.deg2rad(25))


def test_unreachable_poses_are_flagged_not_raised(table):
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 0, 3] = [2.0, 3.0, -5.0]
    pr = table.project(T)
    assert not pr.ok.any()
    assert np.isinf(pr.position_error).all()
    empty = table.project(np.zeros((0, 4, 4)))
    assert empty.joints.shape == (0, 6) and empty.ok.shape == (0,)


def test_lateral_camera_offset_is_exact_on_grid_poses(table):
    arm = ArmModel(RobotConfig(grid=SMALL, hand_eye_xyz=(0.03, -0.02, 0.06), hand_eye_rpy=(0, 0, 0.7)))
    tab = ReachabilityTable.build(arm)
    rows = np.flatnonzero(tab.valid.ravel())[::997][:40]
    q = tab.joints(rows)
    q[:, 5] = np.linspace(-3, 3, len(q))
    pr = tab.project(arm.camera_pose(q))
    assert np.max(pr.position_error) < 1e-5 and np.max(pr.angle_error) < 1e-3


def test_cache_round_trip_and_rebuild(tmp_path, arm, table, monkeypatch, caplog):
    first = ReachabilityTable.load_or_build(arm, tmp_path)
    path = cache_path(arm, tmp_path)
    assert path.exists()
    monkeypatch.setattr(ReachabilityTable, "build", classmethod(lambda cls, m: pytest.fail("rebuilt")))
    again = ReachabilityTable.load_or_build(arm, tmp_path)
    np.testing.assert_array_equal(again.valid, first.valid)
    np.testing.assert_array_equal(again.rest_position, first.rest_position)
    monkeypatch.undo()
    path.write_bytes(b"not a zip file")
    with caplog.at_level(logging.WARNING):
        rebuilt = ReachabilityTable.load_or_build(arm, tmp_path)
    assert "unusable" in caplog.text
    assert len(rebuilt) == len(first)
    assert ReachabilityTable.load(arm, path).key == first.key  # rewritten after the rebuild


def test_cache_key_follows_grid_camera_and_urdf(tmp_path, arm):
    other_grid = ArmModel(RobotConfig(grid=[12, 11, 11, 8, 10]))
    other_cam = ArmModel(RobotConfig(grid=SMALL, hand_eye_xyz=(0, 0, 0.05)))
    urdf = tmp_path / "lite6.urdf"
    urdf.write_text(PACKAGED_URDF.read_text().replace('xyz="0 0 0.2435"', 'xyz="0 0 0.25"'))
    other_urdf = ArmModel(RobotConfig(grid=SMALL, urdf=str(urdf)))
    keys = {cache_key(m) for m in (arm, other_grid, other_cam, other_urdf)}
    assert len(keys) == 4
    table = ReachabilityTable.build(arm)
    table.save(tmp_path / "t.npz")
    with pytest.raises(ValueError, match="another"):
        ReachabilityTable.load(other_grid, tmp_path / "t.npz")


def test_joint1_off_the_base_axis_uses_per_value_validity(tmp_path):
    # joint 1 offset sideways and tilted: the arm is no longer symmetric about the base z axis
    urdf = tmp_path / "offset.urdf"
    text = PACKAGED_URDF.read_text().replace(
        '<origin xyz="0 0 0.2435" rpy="0 0 0"/>', '<origin xyz="0.05 0.02 0.2435" rpy="0.3 0 0"/>'
    )
    urdf.write_text(text)
    arm = ArmModel(RobotConfig(grid=[8, 9, 9, 6, 7], urdf=str(urdf)))
    tab = ReachabilityTable.build(arm)
    rows = np.arange(tab.valid.size)
    q = tab.joints(rows)
    expect = arm.self_collision_free(arm.frame_poses_torch(q))  # the table was built in float32
    np.testing.assert_array_equal(tab.valid.ravel(), expect)
    assert len({row.tobytes() for row in tab.valid}) > 1
    pick = rows[expect][::101][:30]
    qp = tab.joints(pick)
    pr = tab.project(arm.camera_pose(qp))
    assert np.max(pr.position_error) < 1e-5
