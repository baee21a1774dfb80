"""The gs3lam backbone: the feature decoder learns and stays neutral at zero features, the
cross-entropy / log C semantic term under the robust-mapping weights, the scale bounds, the
random-sampling keyframe schedule, checkpoints with the decoder and PLY export."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from octosplat.core.interfaces import BuildContext
from octosplat.core.types import NUM_CLASSES, SemanticClass
from octosplat.splat.conformance import NO_PRUNING
from octosplat.splat.export import read_ply
from octosplat.splat.toy_scene import toy_frames
from octosplat_gs3lam.backbone import (
    SH_C0,
    GS3LAMBackbone,
    GS3LAMConfig,
    cross_entropy_term,
    rskm_order,
    scale_bound_terms,
)

FRUIT, LEAF = int(SemanticClass.FRUIT), int(SemanticClass.LEAF)


def _backbone(seed: int = 0, **fields) -> GS3LAMBackbone:
    return GS3LAMBackbone(GS3LAMConfig(**{"downscale": 2, **fields}), BuildContext(seed=seed, device="cpu"))


def _two_class_frame(width: int = 32, height: int = 24):
    """A toy frame relabelled: fruit on the left half of the image, leaf on the right."""
    frame = toy_frames(1, width, height, seed=3)[0]
    labels = np.full((height, width), LEAF, dtype=np.int64)
    labels[:, : width // 2] = FRUIT
    return dataclasses.replace(frame, labels=labels, confidence=np.ones((height, width), np.float32))


def _rendered_accuracy(backbone: GS3LAMBackbone, frame) -> float:
    out = backbone.render(frame.intrinsics, frame.T_world_cam)
    covered = out.alpha > 0.5
    return float((out.semantics.argmax(-1) == frame.labels)[covered].mean())


def test_the_decoder_receives_gradients_and_learns_a_two_class_labelling() -> None:
    frame = _two_class_frame()
    backbone = _backbone(
        downscale=1, feature_init="zero", pruning=NO_PRUNING, lr={"features": 0.05, "decoder": 0.05}
    )
    assert backbone.add_frame(frame) > 0
    before = backbone.decoder.weight.detach().clone()
    assert _rendered_accuracy(backbone, frame) < 0.6, "zero features: uniform, argmax is class 0"
    for _ in range(40):
        backbone.optimize(1)
    assert not torch.equal(backbone.decoder.weight.detach(), before)
    assert _rendered_accuracy(backbone, frame) > 0.95
    labels = backbone.class_labels()
    source = backbone.store["source_label"]
    assert float((labels == source).float().mean()) > 0.9, "per-Gaussian classes follow the labels"
    # The decoder itself gets a non-zero gradient from the semantic term.
    backbone.zero_grad()
    loss, values = backbone.mapping_loss(0)
    loss.backward()
    assert backbone.decoder.weight.grad is not None and bool((backbone.decoder.weight.grad != 0).any())
    assert values["semantic"] < 0.3


def test_zero_features_stay_uniform_after_the_decoder_learnt() -> None:
    backbone = _backbone()
    frames = toy_frames(2, 64, 48, seed=3)
    backbone.add_frame(frames[0])
    backbone.optimize(5)
    n = backbone.num_gaussians
    assert backbone.decoder.bias is None, "a bias-free decoder: zero features decode to zero logits"
    probs = backbone.decode(backbone.neutral_semantics(4)).detach()
    assert torch.allclose(probs, torch.full((4, NUM_CLASSES), 1.0 / NUM_CLASSES))
    backbone.store.set_values("features", backbone.neutral_semantics(n))
    assert torch.allclose(backbone.semantic_probs(), torch.full((n, NUM_CLASSES), 1.0 / NUM_CLASSES))
    assert bool((backbone.class_labels() == -1).all())


def test_random_features_follow_gs3lam_and_are_not_uniform() -> None:
    backbone = _backbone()
    backbone.add_frame(toy_frames(1, 64, 48, seed=3)[0])
    f = backbone.store["features"].detach()
    assert f.shape[1] == 16
    bound = 0.5 / SH_C0
    assert float(f.min()) >= -bound and float(f.max()) <= bound and float(f.std()) > 0.5
    probs = backbone.semantic_probs()
    assert torch.allclose(probs.sum(1), torch.ones(len(probs)), atol=1e-5)
    assert float((probs - 1.0 / NUM_CLASSES).abs().max()) > 0.1


def test_cross_entropy_term_is_normalised_masked_and_pixel_weighted() -> None:
    decoder = torch.nn.Linear(4, NUM_CLASSES, bias=False)
    torch.nn.init.zeros_(decoder.weight)
    fn = cross_entropy_term(decoder)
    features = torch.randn(5, 6, 4)
    onehot = torch.nn.functional.one_hot(torch.randint(0, NUM_CLASSES, (5, 6)), NUM_CLASSES).float()
    assert float(fn(features, onehot, None, None).detach()) == pytest.approx(1.0), (
        "uniform logits: CE = log C"
    )
    with torch.no_grad():
        decoder.weight.copy_(torch.randn(NUM_CLASSES, 4))
        logits = decoder(features)
    ce = torch.nn.functional.cross_entropy(
        logits.reshape(-1, NUM_CLASSES), onehot.argmax(-1).reshape(-1), reduction="none"
    ).reshape(5, 6) / math.log(NUM_CLASSES)
    mask = torch.zeros(5, 6, dtype=torch.bool)
    mask[:2] = True
    weight = torch.rand(5, 6)
    expected = (ce * weight)[mask].mean()
    assert float(fn(features, onehot, mask, weight).detach()) == pytest.approx(float(expected), rel=1e-5)


def test_the_semantic_term_takes_the_robust_mapping_weights() -> None:
    backbone = _backbone(mixins=["robust_mapping"])
    frame = toy_frames(1, 64, 48, seed=3)[0]
    confidence = np.random.default_rng(0).uniform(0.2, 1.0, frame.depth.shape).astype(np.float32)
    backbone.add_frame(dataclasses.replace(frame, confidence=confidence))
    assert float(backbone.store["features"].detach().abs().max()) == 0.0, "robust mapping: neutral features"
    backbone.store.set_values("features", torch.randn(backbone.num_gaussians, 16))
    targets = backbone.mapping_targets(0)
    terms = backbone.loss_terms(targets)
    assert terms["semantic"].weight == 0.01 and terms["semantic"].alpha is None
    assert {"scale_big", "scale_small"} <= set(terms)
    mixin = backbone.mixins[0]
    mixin.configure_losses(backbone, terms, targets)
    semantic = terms["semantic"]
    assert semantic.weight == mixin.config.lambda_semantic
    assert torch.equal(semantic.pixel_weight, targets.confidence**mixin.config.confidence_exponent)
    with torch.no_grad():
        view = backbone.render_view(backbone.keyframes[0].camera)
        weighted = semantic.evaluate(view, targets)
        semantic.pixel_weight = None
        assert float(weighted) != pytest.approx(float(semantic.evaluate(view, targets)))


def test_scale_bounds_penalise_only_the_outliers() -> None:
    radii = torch.cat([torch.linspace(0.008, 0.012, 100), torch.tensor([0.05, 1e-4])])
    log_scales = torch.log(radii)[:, None].requires_grad_(True)
    big, small = scale_bound_terms(log_scales)
    assert float(big.detach()) == pytest.approx(0.05, rel=1e-5), "the one radius above mean + 2 std"
    assert float(small.detach()) == pytest.approx(-math.log(1e-4), rel=1e-5), (
        "the one radius below mean - 2 std"
    )
    (big + small).backward()
    grad = log_scales.grad[:, 0]
    assert float(grad[100]) > 0 and float(grad[101]) < 0, "shrink the big one, grow the small one"
    assert bool((grad[:100] == 0).all()), "radii within the bounds receive no gradient"
    uniform = torch.log(torch.full((10, 1), 0.01)).requires_grad_(True)
    assert [float(t.detach()) for t in scale_bound_terms(uniform)] == [0.0, 0.0]


def test_rskm_order_uses_the_newest_every_interval_and_all_keyframes_otherwise() -> None:
    rng = np.random.default_rng(0)
    order = rskm_order(0, 600, 4, 5, rng)
    assert all(order[i] == 3 for i in range(0, 600, 5))
    others = [order[i] for i in range(600) if i % 5]
    counts = np.bincount(others, minlength=4)
    assert counts.min() > 80, f"uniform over all keyframes: {counts}"
    assert rskm_order(3, 4, 1, 5, rng) == [0, 0, 0, 0]
    assert rskm_order(3, 3, 2, 5, np.random.default_rng(1))[2] == 1, "iteration 5 is the newest"


def test_mapping_follows_the_rskm_schedule() -> None:
    frames = toy_frames(3, 32, 24, seed=3)
    for choice in ("rskm", "window"):
        backbone = _backbone(frame_choice=choice, pruning=NO_PRUNING)
        seen: list[int] = []
        step = backbone._mapping_step

        def recording(index, step=step, seen=seen):
            seen.append(index)
            return step(index)

        backbone._mapping_step = recording
        for frame in frames:
            backbone.add_frame(frame)
            seen.clear()
            backbone.optimize(10)
        if choice == "rskm":
            assert seen[0] == seen[5] == 2 and len(seen) == 10
        else:
            assert sorted(seen[:3]) == [0, 1, 2], "the window cycles through its keyframes"


def test_a_checkpoint_round_trip_restores_the_decoder() -> None:
    frames = toy_frames(2, 32, 24, seed=3)
    first = _backbone(seed=1)
    first.add_frame(frames[0])
    first.optimize(4)
    state = first.state_dict()
    saved = state["extra"]["decoder"]
    assert [tuple(v.shape) for v in saved["values"]] == [(NUM_CLASSES, 16)] and saved["lr"] == 5e-4
    second = _backbone(seed=2)
    assert not torch.equal(second.decoder.weight, first.decoder.weight), "seeded differently"
    second.load_state_dict(state)
    assert torch.equal(second.decoder.weight, first.decoder.weight)
    assert torch.equal(second.semantic_probs(), first.semantic_probs())
    for backbone in (first, second):
        backbone.add_frame(frames[1])
        backbone.optimize(3)
    assert torch.allclose(first.decoder.weight, second.decoder.weight, atol=1e-7)
    assert torch.allclose(first.store["features"], second.store["features"], atol=1e-6)


def test_ply_carries_the_features_and_the_decoded_probabilities(tmp_path) -> None:
    backbone = _backbone(feature_dim=5)
    backbone.add_frame(toy_frames(1, 32, 24, seed=3)[0])
    raw = read_ply(backbone.export_ply(tmp_path / "map.ply"))
    assert len(raw) == backbone.num_gaussians
    assert {"x", "scale_0", "opacity", "f_dc_0"} <= set(raw.dtype.names)
    features = np.stack([raw[f"feature_{i}"] for i in range(5)], axis=1)
    np.testing.assert_allclose(features, backbone.store["features"].detach().numpy(), rtol=1e-6)
    probs = np.stack([raw[f"semantic_{i}"] for i in range(NUM_CLASSES)], axis=1)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-5)
