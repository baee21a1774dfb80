"""Forward kinematics of the arm and its tip camera, with a simple self-collision rule.

Two implementations of the same chain from the checked URDF (:mod:`octosplat.robot.urdf`):
pytorch-kinematics, which evaluates the big FK-table grids, and a float64 numpy product of the
joint transforms, which answers the small batches of planning (tens of times faster there, and
free of torch's thread pool); the tests hold them to each other. Poses are in the arm base
frame (``link_base``) unless a name says ``world``; the chain is
``T_world_cam = T_world_base @ T_base_arm @ FK(q) @ T_flange_cam``. No planning happens here.
"""

from __future__ import annotations

import logging

import numpy as np
import pytorch_kinematics as pk
import torch

from octosplat.core.errors import ValidationError
from octosplat.core.types import check_rigid
from octosplat.robot.config import RobotConfig
from octosplat.robot.urdf import RobotModelError, UrdfChain, read_urdf

log = logging.getLogger(__name__)

NUM_JOINTS = 6
COLLISION_POINTS = ("elbow", "forearm", "wrist", "flange", "camera")
"""Names of the rows of :meth:`ArmModel.collision_points`, in order."""


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """[3, 3] rotation of URDF roll-pitch-yaw angles (radians): ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def pose_matrix(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """[4, 4] rigid transform of a translation (metres) and URDF roll-pitch-yaw (radians)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def _axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """[N, 4, 4] rotations by ``angles`` [N] (radians) about the unit ``axis`` [3] (Rodrigues)."""
    c, s = np.cos(angles), np.sin(angles)
    R = np.zeros((len(angles), 4, 4))
    R[:, 3, 3] = 1.0
    if axis[0] == 0.0 and axis[1] == 0.0:  # about +-z, the usual case
        sz = s * np.sign(axis[2])
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -sz, sz, c, 1.0
        return R
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    R[:, :3, :3] = np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * (K @ K)
    return R


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[N] distance of points ``p`` [N, 3] to segments ``a`` -> ``b`` (each [N, 3])."""
    ab = b - a
    t = np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    closest = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    return np.linalg.norm(p - closest, axis=1)


class ArmModel:
    """A 6-joint arm with a camera on its flange whose optical axis is the last joint's axis.

    Args:
        config: the ``robot:`` section (URDF, hand-eye and mounting transforms, limits rule).

    Raises:
        RobotModelError: when the URDF cannot be read (names the file and the element) or the
            chain does not have exactly six moving joints.
        ValidationError: when the hand-eye rotation tilts the optical axis off the flange z axis.
    """

    def __init__(self, config: RobotConfig | None = None) -> None:
        self.config = config or RobotConfig()
        cfg = self.config
        self.urdf: UrdfChain = read_urdf(cfg.urdf_path(), cfg.base_link, cfg.flange_link)
        actuated = self.urdf.actuated
        if len(actuated) != NUM_JOINTS or any(j.type != "revolute" for j in actuated):
            raise RobotModelError(
                f"{self.urdf.path}: chain {cfg.base_link} -> {cfg.flange_link}",
                [f"{j.name} ({j.type})" for j in actuated],
                f"{NUM_JOINTS} revolute joints",
            )
        try:  # two chains: ``Chain.to`` converts in place
            chain = pk.build_serial_chain_from_urdf(self.urdf.text, cfg.flange_link, cfg.base_link)
            chain32 = pk.build_serial_chain_from_urdf(self.urdf.text, cfg.flange_link, cfg.base_link)
        except Exception as e:  # the parser's own errors carry no file name
            raise RobotModelError(
                f"{self.urdf.path}: (kinematic chain)", str(e), "a URDF pytorch-kinematics reads"
            ) from None
        self.joint_names: tuple[str, ...] = tuple(j.name for j in actuated)
        if tuple(chain.get_joint_parameter_names()) != self.joint_names:
            raise RobotModelError(
                f"{self.urdf.path}: (joint order)", chain.get_joint_parameter_names(), str(self.joint_names)
            )
        self._offsets = [pose_matrix(j.xyz, j.rpy) for j in self.urdf.joints]
        self._axes = [np.asarray(j.axis) if j.type == "revolute" else None for j in self.urdf.joints]
        self.lower = np.array([j.lower for j in actuated])
        self.upper = np.array([j.upper for j in actuated])
        self._chain64 = chain.to(dtype=torch.float64)
        self._chain32 = chain32.to(dtype=torch.float32)
        names = [chain.idx_to_frame[i] for i in range(len(chain.idx_to_frame))]
        child = [j.child for j in actuated]
        # Chain frames used here and by the table, named by the joint that moves them.
        self.frame_index: dict[str, int] = {
            "shoulder": names.index(child[1]),
            "elbow": names.index(child[2]),
            "wrist": names.index(child[4]),
            "flange": names.index(cfg.flange_link),
            "link1": names.index(child[0]),
            "joint6": names.index(child[5]),
        }
        self.T_flange_cam = pose_matrix(cfg.hand_eye_xyz, cfg.hand_eye_rpy)
        self.T_base_arm = pose_matrix(cfg.mount_xyz, cfg.mount_rpy)
        self.axis6 = np.asarray(actuated[5].axis)
        """[3] unit joint-6 axis in its child link's frame."""
        zero = self.frame_poses(np.zeros(NUM_JOINTS))[:, 0]
        self.T_joint6_cam = (
            np.linalg.inv(zero[self.frame_index["joint6"]])
            @ zero[self.frame_index["flange"]]
            @ self.T_flange_cam
        )
        """[4, 4] camera pose in the frame joint 6 turns (its child link at joint 6 = 0)."""
        t = self.T_joint6_cam[:3, 3]
        self.camera_axis_offset = float(np.linalg.norm(t - (t @ self.axis6) * self.axis6))
        """Distance (m) of the camera centre from the joint-6 axis."""
        if float(self.T_joint6_cam[:3, 2] @ self.axis6) < 1.0 - 1e-6:
            raise ValidationError(
                "robot.hand_eye_rpy",
                list(cfg.hand_eye_rpy),
                "a rotation keeping the optical axis on the joint 6 axis (for the Lite 6: roll = pitch = 0)",
            )

    # -- forward kinematics ----------------------------------------------------------------
    def _check_joints(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
            raise ValidationError("joints", f"shape {q.shape}", f"[N, {NUM_JOINTS}] radians")
        if not np.all(np.isfinite(q)):
            raise ValidationError("joints", "non-finite values", "finite radians")
        return q

    def frame_poses(self, q: np.ndarray) -> np.ndarray:
        """Poses of every chain frame in the arm base frame (float64 numpy chain).

        Args:
            q: [N, 6] joint angles in radians (a single [6] configuration is accepted).

        Returns:
            [F, N, 4, 4] float64, frames in chain order from ``base_link`` (the base, then the
            child link of every joint on the chain).
        """
        q = self._check_joints(q)
        n = len(q)
        T = np.broadcast_to(np.eye(4), (n, 4, 4))
        out = [T]
        k = 0
        for offset, axis in zip(self._offsets, self._axes):
            T = T @ offset
            if axis is not None:
                T = T @ _axis_rotations(axis, q[:, k])
                k += 1
            out.append(T)
        return np.stack(out)

    def frame_poses_torch(self, q: np.ndarray, precise: bool = False) -> np.ndarray:
        """Like :meth:`frame_poses`, by pytorch-kinematics (float32 unless ``precise``; the
        library reads URDF origins in float32, so either agrees with the numpy chain to ~1e-7)."""
        q = self._check_joints(q)
        chain = self._chain64 if precise else self._chain32
        dtype = torch.float64 if precise else torch.float32
        with torch.no_grad():
            T = chain.forward_kinematics_tensor(torch.as_tensor(q, dtype=dtype))
        return T.numpy()

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        """[N, 4, 4] float64 ``T_arm_flange`` of joint angles ``q`` [N, 6] (radians)."""
        return self.frame_poses(q)[self.frame_index["flange"]]

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """[N, 4, 4] float64 ``T_arm_cam`` (OpenCV camera axes) of joint angles ``q`` [N, 6]."""
        return self.flange_pose(q) @ self.T_flange_cam

    def camera_pose_world(self, q: np.ndarray, T_world_base: np.ndarray) -> np.ndarray:
        """[N, 4, 4] float64 ``T_world_cam`` for the mobile base at ``T_world_base`` [4, 4]."""
        T_world_base = check_rigid(T_world_base, "T_world_base")
        return (T_world_base @ self.T_base_arm) @ self.camera_pose(q)

    def roll_pose(self, T_joint6: np.ndarray, q6: np.ndarray) -> np.ndarray:
        """[N, 4, 4] camera poses ``T_joint6 @ Rot(axis6, q6) @ T_joint6_cam``.

        Args:
            T_joint6: [N, 4, 4] pose of joint 6's child link at joint 6 = 0 (from :meth:`frame_poses`).
            q6: [N] joint-6 angles, radians.
        """
        rot = _axis_rotations(self.axis6, np.asarray(q6, dtype=np.float64).reshape(-1))
        return np.asarray(T_joint6, dtype=np.float64) @ rot @ self.T_joint6_cam

    def roll_to_match(self, T_joint6: np.ndarray, x_axis: np.ndarray) -> np.ndarray:
        """[N] joint-6 angles (radians, unwrapped) turning the camera x axis onto ``x_axis`` [N, 3]
        (world or arm frame like ``T_joint6``) as closely as the roll allows."""
        a = self.axis6
        want = np.einsum("nji,nj->ni", np.asarray(T_joint6)[:, :3, :3], x_axis)  # in the joint-6 frame
        have = self.T_joint6_cam[:3, 0]
        want_p = want - np.outer(want @ a, a)
        have_p = have - (have @ a) * a
        cross = np.cross(np.broadcast_to(have_p, want_p.shape), want_p) @ a
        return np.arctan2(cross, want_p @ have_p)

    def axis_point(self, T_cam: np.ndarray) -> np.ndarray:
        """[N, 3] point of the joint-6 axis nearest to the camera centre, for camera poses [N, 4, 4]
        (the same for every joint-6 angle: what the FK table stores as the camera's position)."""
        M = self.T_joint6_cam
        along = float(M[:3, 3] @ self.axis6) * self.axis6
        offset_cam = M[:3, :3].T @ (along - M[:3, 3])
        T_cam = np.asarray(T_cam, dtype=np.float64)
        return T_cam[:, :3, 3] + T_cam[:, :3, :3] @ offset_cam

    def joint1_motion(self, q1: np.ndarray) -> np.ndarray:
        """[N, 4, 4] rigid motion ``A`` with ``FK(q1, rest) = A(q1) @ FK(0, rest)`` for any ``rest``.

        ``A(q1) = T_link1(q1) @ T_link1(0)^-1``: joint 1 moves everything after it rigidly, so a
        table over joints 2-5 is turned into one over joints 1-5 by composing with ``A``.
        """
        q1 = np.asarray(q1, dtype=np.float64).reshape(-1)
        q = np.zeros((len(q1) + 1, NUM_JOINTS))
        q[1:, 0] = q1
        T1 = self.frame_poses(q)[self.frame_index["link1"]]
        return T1[1:] @ np.linalg.inv(T1[0])

    # -- limits and self-collision ------------------------------------------------------------
    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """[N] bool: every joint of ``q`` [N, 6] lies within the URDF limits."""
        q = self._check_joints(q)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=1)

    def collision_points(self, frames: np.ndarray) -> np.ndarray:
        """Points of the arm checked against itself and the map, from :meth:`frame_poses`.

        Args:
            frames: [F, N, 4, 4] chain frame poses (any frame, e.g. arm base or world).

        Returns:
            [N, 5, 3] positions of :data:`COLLISION_POINTS`: elbow (joint 3), forearm middle,
            wrist (joint 5), flange and camera centre, in the frame of ``frames``.
        """
        elbow = frames[self.frame_index["elbow"], :, :3, 3]
        wrist = frames[self.frame_index["wrist"], :, :3, 3]
        F = frames[self.frame_index["flange"]]
        cam = F[:, :3, 3] + F[:, :3, :3] @ self.T_flange_cam[:3, 3].astype(F.dtype)
        return np.stack([elbow, 0.5 * (elbow + wrist), wrist, F[:, :3, 3], cam], axis=1)

    def self_collision_free(self, frames: np.ndarray) -> np.ndarray:
        """[N] bool: the documented self-collision rule holds for arm-base-frame ``frames``.

        The rule (arm base frame, metres, limits from the config):
            * elbow, forearm, wrist, flange and camera are at least ``min_height`` above the
              base plate (z = 0): nothing dips below the mounting plate;
            * wrist, flange and camera stay outside the base column, a cylinder of
              ``column_radius`` about z up to ``column_height``;
            * flange and camera keep ``link_clearance`` from the upper arm (shoulder to elbow
              segment), which removes the forearm folded back onto the upper arm.
        """
        cfg = self.config
        pts = self.collision_points(frames).astype(np.float64)
        ok = np.all(pts[:, :, 2] >= cfg.min_height, axis=1)
        tip = pts[:, 2:]
        in_column = (np.linalg.norm(tip[:, :, :2], axis=2) < cfg.column_radius) & (
            tip[:, :, 2] < cfg.column_height
        )
        ok &= ~np.any(in_column, axis=1)
        shoulder = frames[self.frame_index["shoulder"], :, :3, 3].astype(np.float64)
        elbow = pts[:, 0]
        for k in (3, 4):
            ok &= _segment_distance(pts[:, k], shoulder, elbow) >= cfg.link_clearance
        return ok
