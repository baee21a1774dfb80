"""Sensor models: stereo-like depth noise and the object-level segmentation noise."""

from __future__ import annotations

import numpy as np
import pytest

from octosplat.core.types import CameraIntrinsics
from octosplat.sim.noise import (
    DepthNoiseConfig,
    frame_rng,
    object_label_noise,
    stereo_depth,
    stereo_occlusion,
)

CAM = CameraIntrinsics.from_fov(320, 240, 69.4)


def _textured(shape=(240, 320), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(40, 220, (*shape, 3)).astype(np.uint8)


def _range_only(**kw) -> DepthNoiseConfig:
    return DepthNoiseConfig(occlusion_holes=False, texture_dropout=False, flying_pixels=False, **kw)


def test_depth_error_grows_with_depth_squared() -> None:
    cfg = _range_only(k=0.005)
    stds = []
    zs = [0.3, 0.6, 1.0, 1.5]
    for z in zs:
        depth = np.full((240, 320), z, np.float32)
        noisy = stereo_depth(depth, _textured(), CAM, cfg, frame_rng(1, 0, 2))
        stds.append(float((noisy - depth).std()))
    assert all(a < b for a, b in zip(stds, stds[1:]))
    # sigma = k z^2 within 10 % (76,800 pixels; the correlated half has fewer independent cells)
    assert np.allclose(stds, [0.005 * z * z for z in zs], rtol=0.1)


def test_depth_noise_is_deterministic_per_seed_and_frame() -> None:
    depth = np.full((240, 320), 0.8, np.float32)
    depth[100:150, 100:200] = 0.5
    rgb = _textured()
    cfg = DepthNoiseConfig()
    a = stereo_depth(depth, rgb, CAM, cfg, frame_rng(3, 7, 2))
    b = stereo_depth(depth, rgb, CAM, cfg, frame_rng(3, 7, 2))
    c = stereo_depth(depth, rgb, CAM, cfg, frame_rng(3, 8, 2))
    d = stereo_depth(depth, rgb, CAM, cfg, frame_rng(4, 7, 2))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)


def test_disabled_depth_noise_returns_exact_depth() -> None:
    depth = np.random.default_rng(0).uniform(0.2, 2.0, (240, 320)).astype(np.float32)
    out = stereo_depth(depth, _textured(), CAM, DepthNoiseConfig(enabled=False), frame_rng(0, 0, 2))
    assert np.array_equal(out, depth)


def test_occlusion_holes_lie_left_of_a_near_object() -> None:
    # background at 1.0 m, a box at 0.5 m: with the second camera at +x the background band of
    # width fx * B * (1/0.5 - 1/1.0) left of the box is invisible to it
    depth = np.full((240, 320), 1.0, np.float32)
    depth[:, 150:200] = 0.5
    hidden = stereo_occlusion(depth, CAM.fx, 0.05)
    band = CAM.fx * 0.05 * (1 / 0.5 - 1 / 1.0)
    row = hidden[120]
    cols = np.flatnonzero(row[100:])  # skip the image's left border (no match there)
    cols = cols + 100
    assert cols.min() >= 150 - np.ceil(band) - 1 and cols.max() < 150
    assert abs(len(cols) - band) <= 2
    assert not hidden[:, 150:].any()  # the near object itself is always seen
    # the left border strip of the width of the background disparity has no match
    border = CAM.fx * 0.05 / 1.0
    assert hidden[120, : int(border) - 1].all()


def test_flying_pixels_only_at_depth_edges() -> None:
    depth = np.full((240, 320), 1.2, np.float32)
    depth[60:180, 80:240] = 0.6
    cfg = DepthNoiseConfig(k=0.0, occlusion_holes=False, texture_dropout=False, flying_probability=1.0)
    out = stereo_depth(depth, _textured(), CAM, cfg, frame_rng(0, 0, 2))
    changed = out != depth
    edge = np.zeros_like(changed)
    edge[59:62, 79:242] = edge[178:181, 79:242] = True
    edge[59:181, 79:82] = edge[59:181, 238:241] = True
    assert changed.any()
    assert not (changed & ~edge).any()
    mixed = out[changed]
    assert mixed.min() >= 0.6 - 1e-6 and mixed.max() <= 1.2 + 1e-6


def test_texture_holes_follow_missing_texture() -> None:
    depth = np.full((240, 320), 0.8, np.float32)
    rgb = _textured()
    rgb[:, 160:] = 128  # right half: a flat wall
    cfg = DepthNoiseConfig(k=0.0, occlusion_holes=False, flying_pixels=False, dropout_rate=0.5)
    out = stereo_depth(depth, rgb, CAM, cfg, frame_rng(0, 0, 2))
    holes_flat = float(np.mean(out[:, 170:] == 0))
    holes_textured = float(np.mean(out[:, :150] == 0))
    assert holes_textured < 0.01
    assert 0.3 < holes_flat < 0.7


def test_range_limits_remove_too_near_and_too_far() -> None:
    depth = np.zeros((240, 320), np.float32)
    depth[:, :100], depth[:, 100:200], depth[:, 200:] = 0.05, 0.8, 12.0
    out = stereo_depth(depth, _textured(), CAM, _range_only(k=0.0), frame_rng(0, 0, 2))
    assert (out[:, :100] == 0).all() and (out[:, 200:] == 0).all() and (out[:, 100:200] > 0).all()


# ----------------------------------------------------------------------------- segmentation


def _objects(n_side=40, seed=0):
    """A frame of n_side^2 square objects with random true classes."""
    rng = np.random.default_rng(seed)
    ids = np.arange(n_side * n_side).reshape(n_side, n_side)
    inst = np.kron(ids, np.ones((4, 4), np.int64))
    cls = rng.integers(0, 3, n_side * n_side)
    return cls[inst], inst, cls


@pytest.mark.parametrize("p", [0.7, 0.4, 0.95])
def test_label_noise_keeps_true_class_with_probability_p(p) -> None:
    labels, inst, cls = _objects()
    kept, shifts = 0, []
    n = 0
    for frame in range(5):
        out, conf = object_label_noise(labels, inst, p, seed=11, frame_id=frame)
        per_obj = out[::4, ::4].ravel()  # one pixel per object
        ok = per_obj == cls
        kept += int(ok.sum())
        n += len(cls)
        shifts.append(((per_obj - cls) % 3)[~ok])
        # whole objects: every pixel of an instance carries the same label and confidence
        for a in (out, conf):
            blocks = a.reshape(40, 4, 40, 4)
            assert (blocks == blocks[:, :1, :, :1]).all()
        assert np.allclose(conf[out == labels], p) and np.allclose(conf[out != labels], (1 - p) / 2)
    # binomial test: 8,000 objects, 4 standard deviations
    assert abs(kept / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    shifts = np.concatenate(shifts)
    if len(shifts) > 100:  # wrong labels are uniform over the two other classes
        share = np.mean(shifts == 1)
        assert abs(share - 0.5) < 4 * np.sqrt(0.25 / len(shifts))


def test_label_noise_is_deterministic_and_differs_between_frames() -> None:
    labels, inst, _ = _objects()
    a = object_label_noise(labels, inst, 0.7, 5, 3)[0]
    b = object_label_noise(labels, inst, 0.7, 5, 3)[0]
    c = object_label_noise(labels, inst, 0.7, 5, 4)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # an object's draw does not depend on what else is in view
    crop = object_label_noise(labels[:40, :40], inst[:40, :40], 0.7, 5, 3)[0]
    assert np.array_equal(crop, a[:40, :40])


def test_pixels_without_object_stay_background() -> None:
    labels = np.zeros((10, 10), np.int64)
    inst = np.full((10, 10), -1, np.int64)
    out, conf = object_label_noise(labels, inst, 0.0, 0, 0)
    assert (out == 0).all() and np.allclose(conf, 0.0)
