"""Lite 6 forward kinematics against hand-computed poses and an independent DH model; URDF errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.robot.config import PACKAGED_URDF, RobotConfig
from octosplat.robot.model import ArmModel, pose_matrix
from octosplat.robot.urdf import RobotModelError

# Modified (Craig) DH of the Lite 6, derived independently of the URDF:
# (alpha_{i-1} deg, a_{i-1} m, d_i m, theta offset deg).
MDH = [
    (0, 0, 0.2435, 0),
    (-90, 0, 0, -90),
    (180, 0.2002, 0, -90),
    (90, 0.087, 0.22761, 0),
    (90, 0, 0, 0),
    (-90, 0, 0.0625, 0),
]


def mdh_flange(q: np.ndarray) -> np.ndarray:
    """[4, 4] flange pose of one configuration from the DH table."""
    T = np.eye(4)
    for (alpha, a, d, off), th in zip(MDH, q):
        al, th = np.deg2rad(alpha), th + np.deg2rad(off)
        ca, sa, ct, st = np.cos(al), np.sin(al), np.cos(th), np.sin(th)
        T = T @ np.array(
            [[ct, -st, 0, a], [st * ca, ct * ca, -sa, -sa * d], [st * sa, ct * sa, ca, ca * d], [0, 0, 0, 1]]
        )
    return T


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel()


def test_zero_pose_flange_below_elbow_tool_down(arm):
    T = arm.flange_pose(np.zeros(6))[0]
    np.testing.assert_allclose(T[:3, 3], [0.087, 0.0, 0.1536], atol=1e-4)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_joint1_turns_the_zero_pose_about_the_base_axis(arm):
    T = arm.flange_pose(np.array([np.pi / 2, 0, 0, 0, 0, 0]))[0]
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.087, 0.1536], atol=1e-4)
    T = arm.flange_pose(np.array([np.pi, 0, 0, 0, 0, 0]))[0]
    np.testing.assert_allclose(T[:3, 3], [-0.087, 0.0, 0.1536], atol=1e-4)


def test_joint6_only_rolls_the_flange_about_its_axis(arm):
    q = np.array([0.3, -0.4, 1.2, 0.5, -0.7, 0.0])
    q2 = q.copy()
    q2[5] = 1.1
    T, T2 = arm.flange_pose(np.stack([q, q2]))
    np.testing.assert_allclose(T2[:3, 3], T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(T2[:3, 2], T[:3, 2], atol=1e-12)
    assert np.degrees(np.arccos(T[:3, 0] @ T2[:3, 0])) == pytest.approx(np.degrees(1.1), abs=1e-6)


def test_link_lengths_are_kept_in_every_configuration(arm):
    rng = np.random.default_rng(1)
    q = rng.uniform(arm.lower, arm.upper, (50, 6))
    pts = arm.collision_points(arm.frame_poses(q))
    shoulder = np.array([0.0, 0.0, 0.2435])
    np.testing.assert_allclose(np.linalg.norm(pts[:, 0] - shoulder, axis=1), 0.2002, atol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(pts[:, 2] - pts[:, 0], axis=1), np.hypot(0.087, 0.22761), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.norm(pts[:, 3] - pts[:, 2], axis=1), 0.0625, atol=1e-9)


def test_urdf_chain_matches_the_dh_model(arm):
    rng = np.random.default_rng(2)
    q = rng.uniform(arm.lower, arm.upper, (100, 6))
    T = arm.flange_pose(q)
    ref = np.stack([mdh_flange(qi) for qi in q])
    assert np.abs(T - ref).max() < 1e-12


def test_numpy_chain_matches_pytorch_kinematics(arm, tmp_path):
    rng = np.random.default_rng(3)
    q = rng.uniform(arm.lower, arm.upper, (200, 6))
    fast = arm.frame_poses(q)
    assert fast.shape == (8, 200, 4, 4)
    assert np.abs(fast - arm.frame_poses_torch(q, precise=True)).max() < 1e-6
    assert np.abs(fast - arm.frame_poses_torch(q)).max() < 1e-5
    # joint axes off z and reversed take the general rotation path
    text = PACKAGED_URDF.read_text()
    j2, j4 = text.index('<joint name="joint2"'), text.index('<joint name="joint4"')
    text = text[:j4] + text[j4:].replace('<axis xyz="0 0 1"/>', '<axis xyz="0.6 0 0.8"/>', 1)
    text = text[:j2] + text[j2:].replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 -1"/>', 1)
    path = tmp_path / "axes.urdf"
    path.write_text(text)
    other = ArmModel(RobotConfig(urdf=str(path)))
    assert np.abs(other.frame_poses(q) - other.frame_poses_torch(q, precise=True)).max() < 1e-6
    assert np.abs(other.frame_poses(q) - fast).max() > 0.01  # the axes did change the chain


def test_camera_pose_applies_hand_eye_and_mounting():
    cfg = RobotConfig(hand_eye_xyz=(0.01, -0.02, 0.05), hand_eye_rpy=(0, 0, 0.3), mount_xyz=(0.1, 0, 0.4))
    arm = ArmModel(cfg)
    q = np.array([0.2, 0.1, 1.0, -0.3, 0.6, 0.4])
    T_base = pose_matrix([1.0, 2.0, 0.0], [0, 0, 0.5])
    expect = (
        T_base
        @ pose_matrix([0.1, 0, 0.4], [0, 0, 0])
        @ arm.flange_pose(q)[0]
        @ pose_matrix([0.01, -0.02, 0.05], [0, 0, 0.3])
    )
    np.testing.assert_allclose(arm.camera_pose_world(q, T_base)[0], expect, atol=1e-12)


def test_tilted_camera_axis_is_rejected():
    with pytest.raises(ValidationError, match="robot.hand_eye_rpy"):
        ArmModel(RobotConfig(hand_eye_rpy=(0.2, 0.0, 0.0)))


def test_bad_joint_arrays_are_rejected(arm):
    with pytest.raises(ValidationError, match="joints"):
        arm.flange_pose(np.zeros(5))
    with pytest.raises(ValidationError, match="joints"):
        arm.flange_pose(np.array([0, 0, np.nan, 0, 0, 0]))


def test_self_collision_rule(arm):
    ok = arm.self_collision_free(arm.frame_poses(np.zeros(6)))  # the home pose is physically fine
    assert ok.all()
    # shoulder tipped forward and elbow bent down: camera below the base plate
    low = np.array([0.0, 1.6, 1.2, 0.0, 0.0, 0.0])
    pts = arm.collision_points(arm.frame_poses(low))
    assert pts[0, 4, 2] < 0.05
    assert not arm.self_collision_free(arm.frame_poses(low)).any()
    # home pose with the wrist turned in: the camera swings into the base column
    into_column = np.array([0.0, 0.0, 0.0, 0.0, np.pi / 2, 0.0])
    cam = arm.collision_points(arm.frame_poses(into_column))[0, 4]
    assert np.hypot(cam[0], cam[1]) < arm.config.column_radius and cam[2] < arm.config.column_height
    assert not arm.self_collision_free(arm.frame_poses(into_column)).any()
    # forearm barely unfolded, wrist turned towards the upper arm: outside the column but the
    # camera is closer to the upper arm than the clearance
    near_arm = np.array([0.0, 0.0, 0.2, 0.0, 1.6, 0.0])
    cam = arm.collision_points(arm.frame_poses(near_arm))[0, 4]
    assert np.hypot(cam[0], cam[1]) > arm.config.column_radius
    assert np.hypot(cam[0], cam[2] - 0.2435) < arm.config.link_clearance  # upper arm is vertical here
    assert not arm.self_collision_free(arm.frame_poses(near_arm)).any()
    # the same wrist turned away is fine
    away = np.array([0.0, 0.0, 0.2, 0.0, -1.6, 0.0])
    assert arm.self_collision_free(arm.frame_poses(away)).all()


def test_within_limits(arm):
    assert arm.within_limits(np.zeros((1, 6))).all()
    assert not arm.within_limits(np.array([0, 3.0, 0, 0, 0, 0])).any()


# ----------------------------------------------------------------------------- URDF errors


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return str(path)


def test_malformed_xml_names_file_and_line(tmp_path):
    text = PACKAGED_URDF.read_text().replace("</joint>", "</jiont>", 1)
    path = _write(tmp_path, text)
    with pytest.raises(RobotModelError) as e:
        ArmModel(RobotConfig(urdf=path))
    assert path in e.value.field and "line" in e.value.field


def test_missing_limit_names_the_joint_element(tmp_path):
    text = PACKAGED_URDF.read_text()
    start = text.index('<joint name="joint3"')
    lim = text.index("<limit", start)
    text = text[:lim] + text[text.index("/>", lim) + 2 :]
    path = _write(tmp_path, text)
    with pytest.raises(RobotModelError) as e:
        ArmModel(RobotConfig(urdf=path))
    assert path in e.value.field and "joint[@name='joint3']/limit" in e.value.field


def test_bad_origin_numbers_name_the_attribute(tmp_path):
    text = PACKAGED_URDF.read_text().replace('xyz="0.2002 0 0"', 'xyz="0.2002 zero 0"')
    path = _write(tmp_path, text)
    with pytest.raises(RobotModelError, match=r"joint\[@name='joint3'\]/origin@xyz"):
        ArmModel(RobotConfig(urdf=path))


def test_missing_link_and_missing_file(tmp_path):
    with pytest.raises(RobotModelError, match="link_tool"):
        ArmModel(RobotConfig(flange_link="link_tool"))
    with pytest.raises(RobotModelError, match="nowhere.urdf"):
        ArmModel(RobotConfig(urdf=str(tmp_path / "nowhere.urdf")))


def test_chain_without_six_revolute_joints_is_rejected():
    with pytest.raises(RobotModelError, match="6 revolute joints"):
        ArmModel(RobotConfig(flange_link="link5"))
