"""The learned pixel classifier: training on sim frames, safe model files, inference."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from segmenter_checks import balanced_accuracy, check_segmentation

from octosplat.core.errors import ValidationError
from octosplat_segmenters.pixel_classifier import (
    FEATURES,
    PixelClassifierSegmenter,
    PixelMLP,
    load_model,
    pixel_features,
    save_model,
)
from octosplat_segmenters.train import sample_pixels, train_classifier


@pytest.fixture(scope="module")
def model_path(sim_frames, tmp_path_factory):
    x, y = sample_pixels(sim_frames[:3] + sim_frames[4:7], 3000, np.random.default_rng(0))
    model, stats = train_classifier(x, y, hidden=16, steps=250, seed=0)
    assert stats["train_accuracy"] > 0.7
    return save_model(model, tmp_path_factory.mktemp("model") / "pc.npz", {"note": "test"})


def test_features_have_the_declared_layout(sim_frames) -> None:
    f = pixel_features(sim_frames[0].rgb)
    assert f.shape == (120, 160, len(FEATURES)) and f.dtype == np.float32 and np.all(np.isfinite(f))


def test_trained_classifier_beats_chance_on_held_out_frames(model_path, sim_frames) -> None:
    seg = PixelClassifierSegmenter(PixelClassifierSegmenter.Config(model_path=str(model_path)))
    held_out = [sim_frames[3], sim_frames[7]]
    preds, trues = [], []
    for f in held_out:
        s = seg.segment(f)
        check_segmentation(s, f)
        assert s.confidence.min() >= 1.0 / 3 - 1e-6  # a softmax maximum over three classes
        preds.append(s.labels.ravel())
        trues.append(f.ground_truth.labels.ravel())
    assert balanced_accuracy(np.concatenate(preds), np.concatenate(trues)) > 0.6  # chance: 1/3


def test_model_file_round_trips_without_pickle(model_path) -> None:
    with np.load(model_path, allow_pickle=False) as data:
        header = json.loads(data["header"].tobytes().decode())
        assert all(data[k].dtype != object for k in data.files)
    assert header["features"] == list(FEATURES) and header["note"] == "test"
    model, meta = load_model(model_path)
    x = torch.randn(5, len(FEATURES))
    model2 = PixelMLP(hidden=meta["hidden"])
    model2.load_state_dict(model.state_dict())
    assert torch.allclose(model(x), model2(x))


def test_bad_model_files_are_rejected_naming_the_field(tmp_path, model_path) -> None:
    with pytest.raises(ValidationError, match="model_path"):
        PixelClassifierSegmenter(PixelClassifierSegmenter.Config(model_path=str(tmp_path / "missing.npz")))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValidationError, match="model_path"):
        load_model(junk)
    with np.load(model_path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(arrays["header"].tobytes().decode())
    header["features"] = ["r", "g"]
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, **arrays)
    with pytest.raises(ValidationError, match="model_path"):
        load_model(wrong)


def test_train_command_writes_a_model(tmp_path, monkeypatch) -> None:
    from octosplat.cli import main
    from octosplat_segmenters import train

    # a small run: one scene, two frames, a few steps (the defaults train on five scenes)
    monkeypatch.setattr(train, "DEFAULT_SCENES", (("lab", {}),))
    monkeypatch.setattr(train, "HELD_OUT_SCENES", (("lab", {"replica": 2}),))
    out = tmp_path / "m.npz"
    code = main(
        [
            "segmenter",
            "train",
            "--out",
            str(out),
            "--frames",
            "2",
            "--steps",
            "30",
            "--pixels",
            "2000",
            "--width",
            "96",
            "--height",
            "72",
        ]
    )
    assert code == 0 and out.is_file()
    load_model(out)
