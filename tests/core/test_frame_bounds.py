"""Bad pixels cost a pixel, bad frames a ValidationError: never another exception, never a NaN map."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from octosplat.core.errors import FrameError, ValidationError
from octosplat.core.types import (
    FOCAL_RATIO_RANGE,
    MAX_DEPTH_M,
    MAX_TRANSLATION_M,
    MIN_DEPTH_M,
    CameraIntrinsics,
    Frame,
    valid_depth,
)

H, W = 4, 6


def _frame(**kw) -> Frame:
    args = dict(
        rgb=np.zeros((H, W, 3), np.uint8),
        depth=np.ones((H, W), np.float32),
        intrinsics=CameraIntrinsics(W, H, 5.0, 5.0, 3.0, 2.0),
        T_world_cam=np.eye(4),
    )
    args.update(kw)
    return Frame(**args)


def _translated(t: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = t
    return T


# ----------------------------------------------------------------------------- pixels


def test_a_subnormal_depth_pixel_is_an_invalid_pixel_not_an_invalid_frame() -> None:
    d = np.ones((H, W), np.float32)
    d[1, 2] = 1e-45  # the smallest float32 subnormal
    f = _frame(depth=d)
    mask = f.valid_depth_mask()
    assert not mask[1, 2] and mask.sum() == H * W - 1
    assert np.all(np.isfinite(f.backproject()))


def test_the_valid_range_is_stated_and_inclusive() -> None:
    d = np.array(
        [MIN_DEPTH_M, np.nextafter(np.float32(MIN_DEPTH_M), np.float32(0)), MAX_DEPTH_M, MAX_DEPTH_M * 1.01],
        np.float32,
    )
    assert valid_depth(d).tolist() == [True, False, True, False]
    assert valid_depth(np.array([0.5, 2.0], np.float32), max_range=1.0).tolist() == [True, False]
    assert valid_depth(np.array([5.0]), max_range=1e9).tolist() == [True]  # range never beyond MAX


@pytest.mark.parametrize("value", [0.0, -0.0, -1.0, 1e-45, 1e-40, np.nan, np.inf, -np.inf, 1e30, 3e38])
def test_every_kind_of_bad_depth_costs_only_its_pixel(value: float) -> None:
    d = np.full((H, W), 0.8, np.float32)
    d[0, 0] = value
    mask = _frame(depth=d).valid_depth_mask()
    assert not mask[0, 0] and mask.sum() == H * W - 1


# ----------------------------------------------------------------------------- whole frames


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(T_world_cam=_translated(1e300)), "frame.T_world_cam"),
        (dict(T_world_cam=_translated(-2 * MAX_TRANSLATION_M)), "frame.T_world_cam"),
        (dict(T_world_cam=np.diag([1e300, 1e300, 1e300, 1.0])), "frame.T_world_cam"),
        (dict(T_world_cam=[[1, 2], [3]]), "frame.T_world_cam"),
        (dict(T_world_cam=None), "frame.T_world_cam"),
        (dict(T_world_cam="eye"), "frame.T_world_cam"),
        (dict(timestamp=None), "frame.timestamp"),
        (dict(timestamp="12.5"), "frame.timestamp"),
        (dict(timestamp=float("inf")), "frame.timestamp"),
        (dict(frame_id=None), "frame.frame_id"),
        (dict(frame_id=1.5), "frame.frame_id"),
        (dict(depth=[[1.0, 2.0], [3.0]]), "frame.depth"),
        (dict(depth=None), "frame.depth"),
        (dict(rgb=None), "frame.rgb"),
        (dict(intrinsics=None), "frame.intrinsics"),
    ],
)
def test_whole_frame_problems_raise_a_validation_error_naming_the_field(kw, field) -> None:
    with pytest.raises(ValidationError) as e:
        _frame(**kw)
    assert isinstance(e.value, FrameError)
    assert e.value.field == field and field in str(e.value)


def test_a_pose_within_the_bound_is_accepted() -> None:
    T = _translated(0.9 * MAX_TRANSLATION_M)
    f = _frame(T_world_cam=T, timestamp=np.float32(2.5), frame_id=np.int64(7))
    assert f.camera_center[0] == pytest.approx(0.9 * MAX_TRANSLATION_M)
    assert type(f.timestamp) is float and f.timestamp == 2.5
    assert type(f.frame_id) is int and f.frame_id == 7


# ----------------------------------------------------------------------------- intrinsics


@pytest.mark.parametrize(
    "args, field",
    [
        ((W, H, 1e300, 5.0, 3.0, 2.0), "intrinsics.fx"),
        ((W, H, 1e-300, 5.0, 3.0, 2.0), "intrinsics.fx"),
        ((W, H, 5.0, 1e300, 3.0, 2.0), "intrinsics.fy"),
        ((W, H, "a", 5.0, 3.0, 2.0), "intrinsics.fx"),
        ((W, H, None, 5.0, 3.0, 2.0), "intrinsics.fx"),
        ((W, H, True, 5.0, 3.0, 2.0), "intrinsics.fx"),
        ((W, H, 5.0, 5.0, "3", 2.0), "intrinsics.cx"),
        ((W, H, 5.0, 5.0, 3.0, None), "intrinsics.cy"),
        ((W, H, 5.0, 5.0, -0.5, 2.0), "intrinsics.cx"),
        ((W, H, 5.0, 5.0, 3.0, H + 0.5), "intrinsics.cy"),
        ((6.0, H, 5.0, 5.0, 3.0, 2.0), "intrinsics.width"),
        (("6", H, 5.0, 5.0, 3.0, 2.0), "intrinsics.width"),
        ((None, H, 5.0, 5.0, 3.0, 2.0), "intrinsics.width"),
        ((W, True, 5.0, 5.0, 3.0, 2.0), "intrinsics.height"),
        ((W, 100_000, 5.0, 5.0, 3.0, 2.0), "intrinsics.height"),
    ],
)
def test_bad_intrinsics_raise_a_validation_error_not_a_type_error(args, field) -> None:
    with pytest.raises(ValidationError) as e:
        CameraIntrinsics(*args)
    assert e.value.field == field


def test_numpy_integer_sizes_and_scalars_are_converted() -> None:
    k = CameraIntrinsics(np.int32(W), np.uint16(H), np.float32(5.0), 5, np.float64(3.0), np.int64(2))
    assert (type(k.width), type(k.height)) == (int, int) and (k.width, k.height) == (W, H)
    assert all(type(v) is float for v in (k.fx, k.fy, k.cx, k.cy))
    assert k == CameraIntrinsics(W, H, 5.0, 5.0, 3.0, 2.0)
    f = _frame(intrinsics=k)
    assert f.intrinsics.width == W
    assert k.scaled(3, 2).fx == pytest.approx(2.5)


def test_the_focal_range_scales_with_the_image() -> None:
    lo, hi = FOCAL_RATIO_RANGE
    CameraIntrinsics(W, H, lo * W, hi * H, 3.0, 2.0)
    with pytest.raises(ValidationError, match="intrinsics.fx"):
        CameraIntrinsics(W, H, 0.5 * lo * W, 5.0, 3.0, 2.0)


# ----------------------------------------------------------------------------- property


_depth_values = st.one_of(
    st.floats(width=32, allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.sampled_from(
        [float(np.float32(v)) for v in (0.0, 1e-45, 1e-38, MIN_DEPTH_M, MAX_DEPTH_M, 1e30, np.nan, np.inf)]
    ),
    st.floats(0.25, 5.0, width=32),
)
_reals = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.sampled_from([0.0, 1e-300, 1e300, -1.0]),
    st.floats(0.1, 50.0),
    st.none(),
    st.text(max_size=3),
)


@st.composite
def _frame_args(draw):
    h = draw(st.integers(1, 5))
    w = draw(st.integers(1, 5))
    depth = draw(hnp.arrays(np.float32, (h, w), elements=_depth_values))
    size_kind = draw(st.sampled_from([int, np.int32, np.int64, np.uint16, float, str]))
    k = (
        size_kind(w),
        size_kind(h),
        draw(st.one_of(st.floats(0.5, 20.0), _reals)),
        draw(st.one_of(st.floats(0.5, 20.0), _reals)),
        draw(st.one_of(st.floats(0.0, float(w)), _reals)),
        draw(st.one_of(st.floats(0.0, float(h)), _reals)),
    )
    T = np.eye(4)
    translation = st.one_of(st.floats(-10, 10), st.floats(), st.sampled_from([1e300, -2e4, 9e3]))
    T[:3, 3] = draw(hnp.arrays(np.float64, 3, elements=translation))
    if draw(st.booleans()):
        T[:3, :3] *= draw(st.floats(allow_nan=True, allow_infinity=True))
    timestamp = draw(st.one_of(st.floats(0, 1e6), _reals))
    return depth, k, T, timestamp


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_frame_args())
def test_random_frames_either_validate_with_a_finite_in_range_mask_or_raise_validation_error(args) -> None:
    depth, k, T, timestamp = args
    h, w = depth.shape
    try:
        intrinsics = CameraIntrinsics(*k)
        frame = Frame(np.zeros((h, w, 3), np.uint8), depth, intrinsics, T, timestamp=timestamp)
    except ValidationError:
        return
    mask = frame.valid_depth_mask()
    d = frame.depth[mask]
    assert np.all(np.isfinite(d)) and np.all(d >= MIN_DEPTH_M) and np.all(d <= MAX_DEPTH_M)
    assert np.all(np.isfinite(frame.backproject()))
    assert np.all(np.abs(frame.T_world_cam[:3, 3]) <= MAX_TRANSLATION_M)
