"""Keyframes: resampling to the mapping resolution, the mapping window and the iteration order."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.splat.keyframes import Keyframe, iteration_order, mapping_window
from octosplat.splat.toy_scene import toy_frames


def _frame(width: int = 8, height: int = 6, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.3, 1.5, (height, width)).astype(np.float32)
    depth[0, 0] = np.nan
    labels = rng.integers(0, 3, (height, width))
    conf = rng.uniform(0, 1, (height, width)).astype(np.float32)
    rgb = rng.integers(0, 256, (height, width, 3)).astype(np.uint8)
    k = CameraIntrinsics(width, height, 10.0, 11.0, width / 2 + 0.3, height / 2 - 0.2)
    return Frame(rgb, depth, k, np.eye(4), labels=labels, confidence=conf, frame_id=5)


def test_full_resolution_keeps_pixels_and_drops_depth_beyond_range() -> None:
    f = _frame()
    kf = Keyframe.from_frame(f, 1, max_range=1.0)
    expected = np.where(f.valid_depth_mask(1.0), f.depth, 0.0)
    assert np.array_equal(kf.depth.numpy(), expected)
    assert np.array_equal(kf.rgb.numpy(), f.rgb) and np.array_equal(kf.labels.numpy(), f.labels)
    assert kf.camera.intrinsics == f.intrinsics and kf.frame_id == 5


def test_downscale_takes_depth_label_and_confidence_from_one_median_pixel() -> None:
    f = _frame(9, 7)
    kf = Keyframe.from_frame(f, 2, max_range=1.0)
    assert (kf.height, kf.width) == (3, 4)
    valid = f.valid_depth_mask(1.0)
    for r in range(3):
        for c in range(4):
            block = (slice(2 * r, 2 * r + 2), slice(2 * c, 2 * c + 2))
            d = np.where(valid[block], f.depth[block], np.inf).ravel()
            order = np.argsort(d, kind="stable")
            count = int(np.isfinite(d).sum())
            if count == 0:
                assert kf.depth[r, c] == 0
                continue
            src = order[(count - 1) // 2]
            assert kf.depth[r, c] == pytest.approx(d[src])
            assert kf.labels[r, c] == f.labels[block].ravel()[src]
            assert kf.confidence[r, c] == pytest.approx(f.confidence[block].ravel()[src])
            mean = f.rgb[block].reshape(-1, 3).astype(float).mean(0)
            assert np.all(np.abs(kf.rgb[r, c].numpy() - mean) <= 0.5)


def test_downscaled_intrinsics_project_points_consistently() -> None:
    f = _frame(640, 480)
    kf = Keyframe.from_frame(f, 2)
    point = np.array([[0.07, -0.04, 0.6]])
    uv_full = f.intrinsics.K @ point[0] / point[0, 2]
    uv_half, _ = kf.camera.project(point)
    assert np.allclose(uv_half[0], uv_full[:2] / 2.0)
    assert (kf.width, kf.height) == (320, 240)
    with pytest.raises(ValidationError, match="downscale"):
        Keyframe.from_frame(f, 0)


def test_frame_without_segmentation_is_unlabelled() -> None:
    f = dataclasses.replace(_frame(), labels=None, confidence=None)
    kf = Keyframe.from_frame(f, 2)
    assert torch.all(kf.labels == -1) and torch.all(kf.confidence == 0)
    targets = kf.targets()
    assert not targets.labelled.any()


def test_world_points_back_project_exactly() -> None:
    frames = toy_frames(1, 32, 24)
    kf = Keyframe.from_frame(frames[0], 1, max_range=2.0)
    pixels = torch.nonzero(kf.depth > 0)[:50]
    points = kf.world_points(pixels).numpy()
    uv, z = kf.camera.project(points)
    assert np.allclose(uv, pixels.numpy()[:, ::-1] + 0.5, atol=1e-6)
    assert np.allclose(z, kf.depth[pixels[:, 0], pixels[:, 1]].numpy(), atol=1e-6)


def test_state_round_trip() -> None:
    kf = Keyframe.from_frame(_frame(), 2)
    back = Keyframe.from_state_dict(kf.state_dict())
    for name in ("rgb", "depth", "labels", "confidence"):
        assert torch.equal(getattr(kf, name), getattr(back, name))
    assert back.camera.intrinsics == kf.camera.intrinsics
    assert np.array_equal(back.camera.T_world_cam, kf.camera.T_world_cam)


def _keyframes_on_arc(n: int, away: int | None = None) -> list[Keyframe]:
    frames = toy_frames(n, 32, 24)
    if away is not None:  # one keyframe looks away from the plant
        eye = frames[away].T_world_cam[:3, 3]
        T = look_at(eye, eye + np.array([0.0, -1.0, 0.0]))
        frames[away] = dataclasses.replace(frames[away], T_world_cam=T)
    return [Keyframe.from_frame(f, 1, 1.0) for f in frames]


def test_mapping_window_holds_newest_previous_and_overlapping_ones() -> None:
    keyframes = _keyframes_on_arc(8, away=2)
    rng = np.random.default_rng(0)
    window = mapping_window(keyframes, 24, rng)
    assert window[:2] == [7, 6]
    assert 2 not in window, "a keyframe that does not see the new view is not optimised for it"
    assert sorted(window) == [0, 1, 3, 4, 5, 6, 7]
    small = mapping_window(keyframes, 4, rng)
    assert len(small) == 4 and small[:2] == [7, 6] and len(set(small)) == 4
    assert mapping_window(keyframes, 0, rng) == list(range(8))
    assert mapping_window(keyframes[:1], 24, rng) == [0]
    assert mapping_window([], 24, rng) == []


def test_iteration_order_cycles_give_every_member_its_share() -> None:
    rng = np.random.default_rng(1)
    window = list(range(24))
    draws: list[int] = []
    while len(draws) < 60:
        cycle = iteration_order(window, rng)
        assert sorted(cycle) == window
        draws += cycle
    counts = Counter(draws[:60])
    assert set(counts) == set(window)
    assert min(counts.values()) >= 2 and max(counts.values()) <= 3
