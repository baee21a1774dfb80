"""Frame and CameraIntrinsics reject malformed input with messages naming the field."""

import numpy as np
import pytest

from octosplat.core.errors import FrameError, ValidationError
from octosplat.core.geometry import invert, look_at
from octosplat.core.types import CameraIntrinsics, Frame


def _frame(**kw):
    H, W = 4, 6
    args = dict(
        rgb=np.zeros((H, W, 3), np.uint8),
        depth=np.ones((H, W), np.float32),
        intrinsics=CameraIntrinsics(W, H, 5.0, 5.0, 3.0, 2.0),
        T_world_cam=np.eye(4),
    )
    args.update(kw)
    return Frame(**args)


def test_valid_frame_and_backprojection():
    f = _frame(depth=np.full((4, 6), 2.0, np.float32))
    pts = f.backproject()
    assert pts.shape == (24, 3)
    np.testing.assert_allclose(pts[:, 2], 2.0)
    # pixel (u=2, v=1) centre is (2.5, 1.5): x = (2.5 - 3) / 5 * 2 = -0.2, y = (1.5 - 2) / 5 * 2 = -0.2
    np.testing.assert_allclose(pts[1 * 6 + 2], [-0.2, -0.2, 2.0])


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(rgb=np.zeros((4, 6), np.uint8)), "frame.rgb"),
        (dict(rgb=np.zeros((4, 6, 3), np.float32)), "frame.rgb"),
        (dict(depth=np.ones((4, 5), np.float32)), "frame.depth"),
        (dict(depth=np.ones((4, 6), np.uint16)), "frame.depth"),
        (dict(intrinsics=CameraIntrinsics(8, 4, 5.0, 5.0, 3.0, 2.0)), "frame.intrinsics"),
        (dict(T_world_cam=np.eye(3)), "frame.T_world_cam"),
        (dict(T_world_cam=np.diag([1.0, 1.0, 2.0, 1.0])), "frame.T_world_cam"),
        (dict(T_world_cam=np.diag([1.0, 1.0, -1.0, 1.0])), "frame.T_world_cam"),
        (dict(T_world_cam=np.full((4, 4), np.nan)), "frame.T_world_cam"),
        (dict(labels=np.zeros((4, 6), np.int64)), "frame.confidence"),
        (dict(labels=np.full((4, 6), 7), confidence=np.ones((4, 6), np.float32)), "frame.labels"),
        (dict(labels=np.zeros((4, 6), np.float32), confidence=np.ones((4, 6), np.float32)), "frame.labels"),
        (dict(labels=np.zeros((4, 6), int), confidence=np.full((4, 6), 1.5, np.float32)), "frame.confidence"),
        (dict(timestamp=float("nan")), "frame.timestamp"),
    ],
)
def test_malformed_frames_name_the_field(kw, field):
    with pytest.raises(FrameError) as e:
        _frame(**kw)
    assert e.value.field == field
    assert field in str(e.value)


def test_nan_and_zero_depth_are_kept_but_marked_invalid():
    d = np.ones((4, 6), np.float32)
    d[0, 0], d[0, 1], d[0, 2], d[0, 3] = np.nan, 0.0, -1.0, np.inf
    f = _frame(depth=d)
    mask = f.valid_depth_mask(max_range=1.5)
    assert mask.sum() == 20 and not mask[0, :4].any()


@pytest.mark.parametrize(
    "args, field",
    [
        ((0, 4, 5.0, 5.0, 0.0, 2.0), "intrinsics.width"),
        ((6, 4, -1.0, 5.0, 3.0, 2.0), "intrinsics.fx"),
        ((6, 4, 5.0, float("inf"), 3.0, 2.0), "intrinsics.fy"),
        ((6, 4, 5.0, 5.0, 9.0, 2.0), "intrinsics.cx"),
    ],
)
def test_bad_intrinsics(args, field):
    with pytest.raises(ValidationError) as e:
        CameraIntrinsics(*args)
    assert e.value.field == field


def test_look_at_points_the_optical_axis_at_the_target():
    T = look_at([1.0, -0.5, 0.8], [1.0, 0.3, 0.6])
    d = np.array([0.0, 0.8, -0.2])
    np.testing.assert_allclose(T[:3, 2], d / np.linalg.norm(d), atol=1e-12)
    assert T[:3, 1] @ np.array([0, 0, 1.0]) < 0  # image up (-y) points to world up
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    _frame(T_world_cam=T)  # a look-at pose is rigid


def test_planar_pose_turns_about_z_and_keeps_the_position() -> None:
    from octosplat.core.geometry import planar_pose

    T = planar_pose(1.0, -0.5, 0.35, np.pi / 2)
    assert np.allclose(T[:3, 3], [1.0, -0.5, 0.35])
    assert np.allclose(T[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])  # base x now points along world y
    assert np.allclose(T[:3, 2], [0.0, 0.0, 1.0]) and np.allclose(T[3], [0, 0, 0, 1])
