"""Fruit-masked PSNR, SSIM, depth L1 and mIoU on constructed images with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import RenderOutput
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth, SemanticClass
from octosplat.eval.views import (
    ViewMetricsConfig,
    aggregate_view_metrics,
    confusion_matrix,
    masked_psnr,
    masked_ssim,
    ssim_map,
    view_metrics,
    view_metrics_arrays,
)

BG, FRUIT, LEAF = int(SemanticClass.BACKGROUND), int(SemanticClass.FRUIT), int(SemanticClass.LEAF)


def _one_hot(labels: np.ndarray) -> np.ndarray:
    return np.eye(3, dtype=np.float32)[labels]


def _scene(H: int = 40, W: int = 48, seed: int = 0):
    """Reference arrays: a fruit square in the middle, leaves on the left, background elsewhere."""
    rng = np.random.default_rng(seed)
    ref_rgb = rng.integers(60, 190, size=(H, W, 3), dtype=np.uint8)
    labels = np.full((H, W), BG, dtype=np.int64)
    labels[:, :10] = LEAF
    labels[12:28, 16:32] = FRUIT
    depth = np.full((H, W), 0.6, dtype=np.float32)
    return ref_rgb, depth, labels


def test_psnr_of_known_offset_ignores_non_fruit_pixels() -> None:
    ref_rgb, depth, labels = _scene()
    rgb = ref_rgb / 255.0 + 0.1  # MSE 0.01 -> 20 dB on the fruit
    rgb[labels != FRUIT] = 0.0  # wildly wrong elsewhere: must not matter
    m = view_metrics_arrays(rgb, depth, _one_hot(labels), ref_rgb, depth, labels)
    assert m.psnr == pytest.approx(20.0, abs=1e-9)
    assert m.fruit_pixels == 16 * 16 == m.reference_fruit_pixels and m.fruit_coverage == 1.0
    assert masked_psnr(ref_rgb / 255.0, ref_rgb / 255.0, labels == FRUIT) == pytest.approx(100.0)
    assert masked_psnr(rgb, rgb, np.zeros(labels.shape, bool)) is None


def test_ssim_map_matches_a_direct_window_computation() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(size=(20, 22, 3))
    y = np.clip(x + rng.normal(0, 0.1, size=x.shape), 0, 1)
    smap = ssim_map(x, y, 11, 1.5)
    assert smap.shape == (10, 12, 3)
    g = np.exp(-((np.arange(11) - 5.0) ** 2) / (2 * 1.5**2))
    w = np.outer(g, g) / np.outer(g, g).sum()
    for i, j, c in [(0, 0, 0), (4, 7, 1), (9, 11, 2)]:
        px, py = x[i : i + 11, j : j + 11, c], y[i : i + 11, j : j + 11, c]
        mx, my = (w * px).sum(), (w * py).sum()
        vx, vy = (w * px * px).sum() - mx**2, (w * py * py).sum() - my**2
        cxy = (w * px * py).sum() - mx * my
        c1, c2 = 0.01**2, 0.03**2
        ref = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
        assert smap[i, j, c] == pytest.approx(ref, rel=1e-9)


def test_ssim_identical_is_one_and_constant_images_have_the_analytic_value() -> None:
    ref_rgb, depth, labels = _scene()
    m = view_metrics_arrays(ref_rgb / 255.0, depth, _one_hot(labels), ref_rgb, depth, labels)
    assert m.ssim == pytest.approx(1.0)
    flat = np.full((30, 30, 3), 0.5)
    s, n = masked_ssim(flat + 0.1, flat, np.ones((30, 30), bool))
    c1 = 0.01**2
    assert s == pytest.approx((2 * 0.5 * 0.6 + c1) / (0.25 + 0.36 + c1), rel=1e-9)
    assert n == 20 * 20  # window centres at least 5 px from the border


def test_ssim_is_not_diluted_by_masked_out_area() -> None:
    """Zero-filling outside the mask would push SSIM towards 1 as the fruit gets smaller."""
    rng = np.random.default_rng(2)
    ref = rng.uniform(size=(60, 60, 3))
    pred = rng.uniform(size=ref.shape)  # unrelated to the reference: SSIM near 0
    big = np.zeros((60, 60), bool)
    big[10:50, 10:50] = True
    small = np.zeros((60, 60), bool)
    small[20:30, 20:30] = True
    s_big, _ = masked_ssim(pred, ref, big)
    s_small, _ = masked_ssim(pred, ref, small)
    assert abs(s_big) < 0.1 and abs(s_small) < 0.1  # as poor wherever it is measured
    zero_filled, _ = masked_ssim(pred * small[..., None], ref * small[..., None], np.ones((60, 60), bool))
    assert zero_filled > 0.5  # the zeroed area would count as a perfect match
    # changing pixels farther than the window radius from every fruit centre changes nothing
    far = pred.copy()
    far[:5] = 0.0
    assert masked_ssim(far, ref, small)[0] == pytest.approx(s_small)


def test_depth_l1_uses_valid_reference_depth_on_rendered_fruit() -> None:
    ref_rgb, ref_depth, labels = _scene()
    depth = ref_depth + 0.02
    ref_depth = ref_depth.copy()
    ref_depth[12:14, 16:32] = 0.0  # no measurement: ignored
    ref_depth[14:16, 16:32] = 1.5  # beyond max_depth: ignored
    depth[26:28, 16:32] = 0.0  # nothing rendered: excluded from every fruit metric
    depth[labels != FRUIT] += 5.0  # non-fruit errors must not count
    m = view_metrics_arrays(ref_rgb / 255.0, depth, _one_hot(labels), ref_rgb, ref_depth, labels)
    assert m.depth_l1 == pytest.approx(0.02, abs=1e-6)
    assert m.depth_pixels == 10 * 16 and m.fruit_pixels == 14 * 16
    assert m.fruit_coverage == pytest.approx(14 / 16)
    keep_all = ViewMetricsConfig(exclude_unrendered=False)
    m2 = view_metrics_arrays(
        ref_rgb / 255.0, depth, _one_hot(labels), ref_rgb, ref_depth, labels, config=keep_all
    )
    assert m2.depth_pixels == 12 * 16
    assert m2.depth_l1 == pytest.approx((10 * 16 * 0.02 + 2 * 16 * 0.6) / (12 * 16), abs=1e-6)


def test_miou_from_known_confusions() -> None:
    H, W = 10, 10
    gt = np.full((H, W), BG, dtype=np.int64)
    gt[5:] = FRUIT
    pred = gt.copy()
    pred[0, :] = FRUIT  # 10 background pixels rendered as fruit
    ref_rgb = np.zeros((H, W, 3), np.uint8)
    depth = np.full((H, W), 0.5, np.float32)
    m = view_metrics_arrays(np.zeros((H, W, 3)), depth, _one_hot(pred), ref_rgb, depth, gt)
    assert m.iou[BG] == pytest.approx(40 / 50) and m.iou[FRUIT] == pytest.approx(50 / 60)
    assert m.iou[LEAF] is None  # absent from prediction and reference
    assert m.miou == pytest.approx((0.8 + 50 / 60) / 2)
    assert m.confusion[BG, FRUIT] == 10 and m.confusion.sum() == 100
    # a leaf predicted where the reference has none counts against leaf (IoU 0)
    pred2 = pred.copy()
    pred2[9, 0] = LEAF
    m2 = view_metrics_arrays(np.zeros((H, W, 3)), depth, _one_hot(pred2), ref_rgb, depth, gt)
    assert m2.iou[LEAF] == 0.0


def test_low_confidence_reference_labels_are_ignored() -> None:
    ref_rgb, depth, labels = _scene()
    conf = np.full(labels.shape, 0.9, np.float32)
    conf[12:20, 16:32] = 0.3  # below tau = 0.4
    rgb = ref_rgb / 255.0
    rgb[12:20, 16:32] = 1.0  # wrong only where the labels are not trusted
    m = view_metrics_arrays(rgb, depth, _one_hot(labels), ref_rgb, depth, labels, conf)
    assert m.fruit_pixels == 8 * 16 and m.psnr == pytest.approx(100.0)
    assert m.confusion.sum() == labels.size - 8 * 16


def test_view_metrics_from_frames_and_render_output() -> None:
    ref_rgb, depth, labels = _scene()
    H, W = labels.shape
    K = CameraIntrinsics.from_fov(W, H, 60.0)
    gt = GroundTruth(labels=labels, instances=np.full((H, W), -1), depth=depth)
    noisy_labels = np.full_like(labels, LEAF)  # a bad segmenter: must be ignored in simulation
    sim = Frame(
        ref_rgb,
        depth + 0.3,
        K,
        np.eye(4),
        labels=noisy_labels,
        confidence=np.ones((H, W), np.float32),
        ground_truth=gt,
    )
    render = RenderOutput(ref_rgb / 255.0, depth.copy(), _one_hot(labels), np.ones((H, W), np.float32))
    m = view_metrics(render, sim)
    assert m.depth_l1 == pytest.approx(0.0) and m.miou == pytest.approx(1.0)
    lab = Frame(ref_rgb, depth + 0.3, K, np.eye(4), labels=labels, confidence=np.ones((H, W), np.float32))
    m_lab = view_metrics(render, lab)  # no ground truth: the frame's own depth and labels
    assert m_lab.depth_l1 == pytest.approx(0.3, abs=1e-6) and m_lab.miou == pytest.approx(1.0)
    with pytest.raises(ValidationError, match="reference.labels"):
        view_metrics(render, Frame(ref_rgb, depth, K, np.eye(4)))


def test_bad_shapes_name_the_field_and_nan_render_is_counted() -> None:
    ref_rgb, depth, labels = _scene()
    with pytest.raises(ValidationError, match="render.depth"):
        view_metrics_arrays(ref_rgb / 255.0, depth[:-1], _one_hot(labels), ref_rgb, depth, labels)
    with pytest.raises(ValidationError, match="render.semantics"):
        view_metrics_arrays(ref_rgb / 255.0, depth, np.zeros((*labels.shape, 4)), ref_rgb, depth, labels)
    rgb = ref_rgb / 255.0
    rgb[20, 20] = np.nan
    m = view_metrics_arrays(rgb, depth, _one_hot(labels), ref_rgb, depth, labels)
    assert m.nonfinite_render_values == 3
    assert all(math.isfinite(v) for v in (m.psnr, m.ssim, m.depth_l1, m.miou))


def test_view_without_fruit_gives_none_and_aggregate_skips_it() -> None:
    ref_rgb, depth, labels = _scene()
    no_fruit = np.where(labels == FRUIT, BG, labels)
    good = view_metrics_arrays(ref_rgb / 255.0 + 0.1, depth, _one_hot(labels), ref_rgb, depth, labels)
    perfect = view_metrics_arrays(ref_rgb / 255.0, depth, _one_hot(labels), ref_rgb, depth, labels)
    empty = view_metrics_arrays(ref_rgb / 255.0, depth, _one_hot(no_fruit), ref_rgb, depth, no_fruit)
    assert (
        empty.psnr is None and empty.ssim is None and empty.depth_l1 is None and empty.fruit_coverage is None
    )
    s = aggregate_view_metrics([good, perfect, empty])
    assert s.num_views == 3 and s.psnr.count == 2 and s.miou.count == 3
    assert s.psnr.mean == pytest.approx(0.5 * (good.psnr + 100.0))
    assert s.psnr.std == pytest.approx(0.5 * abs(100.0 - good.psnr))
    assert s.dataset_miou == pytest.approx(1.0)
    assert set(s.means()) == {"psnr", "ssim", "depth_l1", "miou"}
    assert aggregate_view_metrics([]).psnr.count == 0


def test_confusion_matrix_ignores_out_of_range_labels() -> None:
    cm = confusion_matrix(np.array([0, 1, 2, 7]), np.array([0, 1, 1, 1]))
    assert cm.tolist() == [[1, 0, 0], [0, 1, 1], [0, 0, 0]]


def test_masked_ssim_equals_the_full_map_averaged_over_the_mask() -> None:
    """SSIM is computed on the mask's bounding box only; that must not change the value."""
    rng = np.random.default_rng(4)
    x, y = rng.uniform(size=(50, 70, 3)), rng.uniform(size=(50, 70, 3))
    full = ssim_map(x, y)
    cases = [(slice(0, 8), slice(None)), (slice(20, 30), slice(60, 70)), (slice(None), slice(None))]
    for rows, cols in cases:
        mask = np.zeros((50, 70), bool)
        mask[rows, cols] = True
        mask &= rng.uniform(size=mask.shape) > 0.3
        s, n = masked_ssim(x, y, mask)
        centres = mask[5:-5, 5:-5]
        assert n == centres.sum() and s == pytest.approx(full[centres].mean(), rel=1e-12)
    assert masked_ssim(x, y, np.pad(np.ones((50, 3), bool), ((0, 0), (0, 67)))) == (None, 0)  # border only


def test_reference_foreground_miou_protocol() -> None:
    H, W = 10, 10
    gt = np.full((H, W), BG, dtype=np.int64)
    gt[5:] = FRUIT
    gt[5:, 8:] = LEAF
    pred = gt.copy()
    pred[0, :] = FRUIT  # background scored as fruit: invisible to this protocol
    pred[9, 0] = BG  # a fruit pixel rendered as background: counts against fruit
    depth = np.full((H, W), 0.5, np.float32)
    cfg = ViewMetricsConfig(miou_protocol="reference_foreground")
    m = view_metrics_arrays(
        np.zeros((H, W, 3)), depth, _one_hot(pred), np.zeros((H, W, 3), np.uint8), depth, gt, config=cfg
    )
    assert m.iou[BG] is None and m.iou[LEAF] == 1.0 and m.iou[FRUIT] == pytest.approx(39 / 40)
    assert m.miou == pytest.approx((1.0 + 39 / 40) / 2) and m.confusion.sum() == 50
