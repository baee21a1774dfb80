"""Collision filtering against the real semantic voxel map: walls, posts, joint paths, first views."""

from __future__ import annotations

import numpy as np
import pytest

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass, Viewpoint
from octosplat.planning.filtering import CollisionChecker, CollisionConfig
from octosplat.plugins import get_registry
from octosplat.robot.config import RobotConfig
from octosplat.robot.model import ArmModel
from octosplat.robot.reachability import ReachabilityTable

BASE = np.eye(4)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel(RobotConfig(grid=[24, 15, 15, 12, 11]))


@pytest.fixture(scope="module")
def table(arm) -> ReachabilityTable:
    return ReachabilityTable.build(arm)


def _map():
    cls = get_registry().get("occupancy", "semantic_voxels")
    return cls(cls.Config())


def _frame(T: np.ndarray, K: CameraIntrinsics, depth: np.ndarray) -> Frame:
    h, w = depth.shape
    labels = np.full((h, w), int(SemanticClass.LEAF), np.int64)
    return Frame(
        np.zeros((h, w, 3), np.uint8),
        depth.astype(np.float32),
        K,
        T,
        labels=labels,
        confidence=np.ones((h, w), np.float32),
    )


def _wall_frame(T: np.ndarray, wall_x: float) -> Frame:
    """What a wide camera at ``T`` sees of a wall at world x = ``wall_x``."""
    K = CameraIntrinsics.from_fov(80, 60, 90.0)
    u, v = np.meshgrid(np.arange(80) + 0.5, np.arange(60) + 0.5)
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1) @ T[:3, :3].T
    return _frame(T, K, (wall_x - T[0, 3]) / d[..., 0])


def _project(table, eye) -> Viewpoint:
    wish = Viewpoint(look_at(np.array(eye), np.array(eye) + [1.0, 0.0, 0.0]))
    out, _ = table.project_viewpoints([wish], BASE, np.zeros(6))
    assert out, f"test pose {eye} should be reachable"
    return out[0]


def test_candidate_behind_a_wall_is_removed(arm, table):
    current = _project(table, [0.1, 0.0, 0.3])
    front = _project(table, [0.18, 0.0, 0.3])
    behind = _project(table, [0.45, 0.0, 0.3])
    wall_x = 0.33
    assert current.position[0] < front.position[0] < wall_x < behind.position[0]
    occ = _map()
    occ.integrate(_wall_frame(current.T_world_cam, wall_x))
    checker = CollisionChecker(occ, arm, BASE, current.joints, CollisionConfig())
    kept, stats = checker.filter([front, behind], current.joints)
    assert kept == [front]
    assert stats.checked == 2 and stats.dropped_pose + stats.dropped_path == 1


def test_first_views_get_through_an_unobserved_world(arm, table):
    current = _project(table, [0.1, 0.0, 0.3])
    cands = [_project(table, [0.18, 0.0, 0.3]), _project(table, [0.45, 0.0, 0.3])]
    checker = CollisionChecker(_map(), arm, BASE, current.joints, CollisionConfig(unknown_margin=100.0))
    kept, stats = checker.filter(cands, current.joints)
    assert kept == cands and stats.dropped_pose == stats.dropped_path == 0


def test_unknown_space_counts_near_observed_surfaces(arm, table):
    current = _project(table, [0.1, 0.0, 0.3])
    aside = _project(table, [0.1, 0.35, 0.35])  # never observed, well away from the wall
    here = arm.collision_points(arm.frame_poses(current.joints))[0]
    there = arm.collision_points(arm.frame_poses(aside.joints))[0]
    assert np.linalg.norm(there[:, None] - here[None], axis=2).min() > CollisionConfig().free_radius
    occ = _map()
    occ.integrate(_wall_frame(current.T_world_cam, 0.33))
    assert occ.state(aside.position[None])[0] == -1  # unknown
    default = CollisionChecker(occ, arm, BASE, current.joints, CollisionConfig())
    assert not default.configs_collide(aside.joints[None])[0]  # unknown, but far from what was seen
    strict = CollisionChecker(occ, arm, BASE, current.joints, CollisionConfig(unknown_margin=100.0))
    assert strict.configs_collide(aside.joints[None])[0]


def test_the_arms_own_space_is_free(arm, table):
    current = _project(table, [0.1, 0.0, 0.3])
    near = _project(table, [0.18, 0.0, 0.3])
    occ = _map()
    occ.integrate(_wall_frame(current.T_world_cam, 0.2))  # a leaf right in front of the camera
    assert CollisionChecker(occ, arm, BASE, None, CollisionConfig()).configs_collide(current.joints[None])[0]
    checker = CollisionChecker(occ, arm, BASE, current.joints, CollisionConfig())
    assert not checker.configs_collide(current.joints[None])[0]  # the arm is there already
    far = CollisionChecker(occ, arm, BASE, current.joints, CollisionConfig(free_radius=0.0))
    assert far.filter([near], current.joints)[0] == []


def _post_map(centre: np.ndarray):
    """A map where a small post at ``centre`` was seen from 0.5 m along -y (nothing else)."""
    K = CameraIntrinsics.from_fov(40, 30, 60.0)
    eye = centre - np.array([0.0, 0.5, 0.0])
    depth = np.zeros((30, 40))
    depth[12:18, 17:23] = 0.5
    occ = _map()
    occ.integrate(_frame(look_at(eye, centre), K, depth))
    return occ


def test_joint_path_through_a_post_is_caught(arm, table):
    mid = _project(table, [0.4, 0.0, 0.3])  # arm stretched forward
    q_a, q_b = mid.joints.copy(), mid.joints.copy()
    q_a[0], q_b[0] = -0.8, 0.8  # swing joint 1 across the post
    cam_a, cam_b = (arm.camera_pose_world(q, BASE)[0] for q in (q_a, q_b))
    occ = _post_map(mid.position)
    assert len(occ.occupied_points()) > 0
    goal = Viewpoint(cam_b, joints=q_b, T_world_base=BASE)
    occupied_only = CollisionConfig(unknown_margin=0.0)
    checker = CollisionChecker(occ, arm, BASE, q_a, occupied_only)
    assert not checker.configs_collide(np.stack([q_a, q_b])).any()  # both ends are clear
    kept, stats = checker.filter([goal], q_a)
    assert kept == [] and stats.dropped_path == 1 and stats.dropped_pose == 0
    # the straight line between the two camera centres passes the post: only the joint path hits it
    line = cam_a[:3, 3] + np.linspace(0.0, 1.0, 50)[:, None] * (cam_b[:3, 3] - cam_a[:3, 3])
    assert not checker.points_collide(line, occupied_only.camera_radius).any()
    unchecked = CollisionChecker(occ, arm, BASE, q_a, CollisionConfig(unknown_margin=0.0, check_path=False))
    assert unchecked.filter([goal], q_a)[0] == [goal]


def test_occupied_sphere_touch_is_exact_at_the_voxel_faces(arm):
    occ = _post_map(np.array([0.4, 0.0, 0.3]))
    checker = CollisionChecker(occ, arm, BASE, None, CollisionConfig(unknown_margin=0.0))
    centres = occ.occupied_points()
    c = centres[np.argmin(centres[:, 2])]  # a voxel of the lowest layer: nothing occupied below it
    h = 0.5 * occ.resolution
    probe = (c - [0.0, 0.0, h + 0.03])[None]  # 3 cm below its bottom face
    assert checker.points_collide(probe, 0.031)[0]
    assert not checker.points_collide(probe, 0.029)[0]


def test_candidates_without_joints_count_as_dropped(arm):
    checker = CollisionChecker(_map(), arm, BASE, None, CollisionConfig())
    kept, stats = checker.filter([Viewpoint(np.eye(4))], None)
    assert kept == [] and stats.dropped_pose == 1
