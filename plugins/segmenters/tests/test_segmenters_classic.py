"""Every segmenter returns labels and confidence of the right shapes and beats chance on sim frames."""

from __future__ import annotations

import numpy as np
import pytest
from segmenter_checks import balanced_accuracy, check_segmentation

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth
from octosplat.plugins import get_registry
from octosplat_segmenters.color import ColorSegmenter, rgb_to_hsv
from octosplat_segmenters.oracle import NoisyOracleSegmenter, OracleSegmenter


def test_segmenters_are_registered() -> None:
    reg = get_registry()
    assert {"oracle", "noisy_oracle", "color", "pixel_classifier"} <= set(reg.names("segmenter"))
    assert reg.get("segmenter", "noisy_oracle").Config().p_correct == 0.7  # Table II


def test_oracle_is_the_ground_truth(sim_frames) -> None:
    seg = OracleSegmenter(OracleSegmenter.Config())
    for f in sim_frames:
        s = seg.segment(f)
        check_segmentation(s, f)
        assert np.array_equal(s.labels, f.ground_truth.labels) and (s.confidence == 1).all()


def test_noisy_oracle_flips_whole_objects_at_rate_1_minus_p(sim_frames) -> None:
    seg = NoisyOracleSegmenter(NoisyOracleSegmenter.Config(p_correct=0.7), BuildContext(seed=4))
    kept = total = 0
    for f in sim_frames:
        s = seg.segment(f)
        check_segmentation(s, f)
        inst, true = f.ground_truth.instances, f.ground_truth.labels
        assert np.allclose(s.confidence[s.labels == true], 0.7)
        assert np.allclose(s.confidence[s.labels != true], 0.15)
        stuff = f.ground_truth.stuff
        assert stuff.any() and np.array_equal(s.labels[stuff], true[stuff])  # the ground keeps its class
        for i in np.unique(inst[(inst >= 0) & ~stuff]):
            m = inst == i
            assert len(np.unique(s.labels[m])) == 1  # one label per object mask
            kept += int(s.labels[m][0] == true[m][0])
            total += 1
    assert total > 200
    assert abs(kept / total - 0.7) < 4 * np.sqrt(0.21 / total)  # binomial, 4 standard deviations
    again = NoisyOracleSegmenter(NoisyOracleSegmenter.Config(p_correct=0.7), BuildContext(seed=4))
    assert np.array_equal(again.segment(sim_frames[0]).labels, seg.segment(sim_frames[0]).labels)


def test_noisy_oracle_can_flip_the_ground_too(sim_frames) -> None:
    seg = NoisyOracleSegmenter(
        NoisyOracleSegmenter.Config(p_correct=0.0, noise_on_stuff=True), BuildContext(seed=4)
    )
    f = sim_frames[0]
    stuff = f.ground_truth.stuff
    assert (seg.segment(f).labels[stuff] != f.ground_truth.labels[stuff]).all()


def test_noisy_oracle_keeps_the_stuff_its_frame_declares() -> None:
    """A frame built by hand (no simulator): the ``ground_truth.stuff`` mask alone decides what
    keeps its class; the frame's extras play no part."""
    H, W = 4, 6
    cam = CameraIntrinsics.from_fov(W, H, 60.0)
    instances = np.arange(H * W, dtype=np.int64).reshape(H, W)  # every pixel its own object
    labels = np.ones((H, W), np.int64)
    stuff = np.zeros((H, W), bool)
    stuff[:2] = True

    def frame(stuff_mask, extras):
        gt = GroundTruth(labels, instances, np.ones((H, W), np.float32), stuff=stuff_mask)
        rgb = np.zeros((H, W, 3), np.uint8)
        return Frame(rgb, np.ones((H, W), np.float32), cam, np.eye(4), ground_truth=gt, extras=extras)

    seg = NoisyOracleSegmenter(NoisyOracleSegmenter.Config(p_correct=0.0), BuildContext(seed=1))
    out = seg.segment(frame(stuff, {"stuff": ~stuff}))
    assert (out.labels[stuff] == 1).all() and (out.confidence[stuff] == 0.0).all()
    assert (out.labels[~stuff] != 1).all()  # p_correct 0: every object flips
    assert (seg.segment(frame(None, {"stuff": stuff})).labels != 1).all()  # no mask: all flip


def test_oracles_do_not_import_the_simulator() -> None:
    import subprocess
    import sys

    code = (
        "import sys, octosplat_segmenters.oracle, octosplat_segmenters.train; "
        "print(sorted(m for m in sys.modules if m.startswith('octosplat.sim')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_oracles_need_simulated_frames() -> None:
    cam = CameraIntrinsics.from_fov(8, 6, 60.0)
    f = Frame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), cam, np.eye(4))
    for seg in (
        OracleSegmenter(OracleSegmenter.Config()),
        NoisyOracleSegmenter(NoisyOracleSegmenter.Config()),
    ):
        with pytest.raises(ValidationError, match="frame.ground_truth"):
            seg.segment(f)


def test_hsv_conversion_matches_colorsys() -> None:
    import colorsys

    rgb = np.random.default_rng(0).integers(0, 256, (30, 40, 3)).astype(np.uint8)
    h, s, v = rgb_to_hsv(rgb)
    ref = np.array([colorsys.rgb_to_hsv(*(px / 255.0)) for px in rgb.reshape(-1, 3)])
    assert np.allclose(h.ravel(), ref[:, 0] * 360.0, atol=1e-3)
    assert np.allclose(s.ravel(), ref[:, 1], atol=1e-6) and np.allclose(v.ravel(), ref[:, 2], atol=1e-6)


def test_hsv_conversion() -> None:
    rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [128, 128, 128]]], np.uint8)
    h, s, v = rgb_to_hsv(rgb)
    assert np.allclose(h[0], [0, 120, 240, 60, 0], atol=1e-3)
    assert np.allclose(s[0], [1, 1, 1, 1, 0]) and np.allclose(v[0, :4], 1)


def test_color_segmenter_beats_chance(sim_frames) -> None:
    seg = ColorSegmenter(ColorSegmenter.Config())
    preds, trues = [], []
    for f in sim_frames:
        s = seg.segment(f)
        check_segmentation(s, f)
        assert s.confidence.min() >= 0.5
        preds.append(s.labels.ravel())
        trues.append(f.ground_truth.labels.ravel())
    assert balanced_accuracy(np.concatenate(preds), np.concatenate(trues)) > 0.7  # chance: 1/3
    # its confidence means something: pixels it is sure about are right more often
    p, t = np.concatenate(preds), np.concatenate(trues)
    c = np.concatenate([seg.segment(f).confidence.ravel() for f in sim_frames])
    assert np.mean(p[c > 0.9] == t[c > 0.9]) > np.mean(p[c < 0.6] == t[c < 0.6])


def test_color_segmenter_misses_green_fruit(lab_frames) -> None:
    # limes are green: colour thresholds call them leaves (why the lab uses a learned model)
    seg = ColorSegmenter(ColorSegmenter.Config())
    f = max(lab_frames, key=lambda fr: np.sum(fr.ground_truth.labels == 1))
    s = seg.segment(f)
    assert np.any(f.ground_truth.labels == 1)
    assert balanced_accuracy(s.labels.ravel(), f.ground_truth.labels.ravel()) > 1 / 3
