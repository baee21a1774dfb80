"""Robust mapping and background pruning: config composition, foreground masking, confidence
weighting, neutral initialisation and pruning, through the backbone contract."""

from __future__ import annotations

import pydantic
import pytest
import torch

from octosplat.core.errors import PluginError
from octosplat.core.types import SemanticClass
from octosplat.plugins import get_registry
from octosplat.splat.mixins import (
    BackgroundPruning,
    BackgroundPruningConfig,
    RobustMapping,
    RobustMappingConfig,
    foreground_mask,
)
from octosplat.splat.objective import MappingTargets, RenderedView, total_loss
from octosplat.splat.semantics import DEFAULT_ENCODING
from octosplat.splat.toy_scene import toy_frames

H, W = 6, 8
BG, FRUIT, LEAF = (int(c) for c in SemanticClass)


def _sgs(**fields):
    cls = get_registry().get("backbone", "sgs")
    return cls(cls.Config(**fields))


def _targets() -> MappingTargets:
    """Columns: 0-1 background, 2-3 fruit, 4-5 leaf, 6 fruit with low confidence, 7 unlabelled;
    the last row has no valid depth."""
    labels = torch.tensor([BG, BG, FRUIT, FRUIT, LEAF, LEAF, FRUIT, -1]).expand(H, W).clone()
    confidence = torch.tensor([0.9, 0.5, 0.9, 0.6, 0.8, 0.45, 0.2, 0.0]).expand(H, W).clone()
    depth = torch.full((H, W), 0.6)
    depth[-1] = 0.0
    targets = MappingTargets(
        rgb=torch.full((H, W, 3), 0.4),
        depth=depth,
        valid_depth=depth > 0,
        labels=labels,
        confidence=confidence,
        labelled=labels >= 0,
    )
    targets.semantics = DEFAULT_ENCODING.encode(labels)
    return targets


def _view(seed: int = 0) -> RenderedView:
    g = torch.Generator().manual_seed(seed)
    return RenderedView(
        rgb=torch.rand(H, W, 3, generator=g).requires_grad_(True),
        depth=(0.5 + torch.rand(H, W, generator=g)).requires_grad_(True),
        alpha=torch.ones(H, W),
        semantics=torch.rand(H, W, 3, generator=g).requires_grad_(True),
    )


def _grads(mixins: list, targets: MappingTargets, view: RenderedView) -> RenderedView:
    backbone = _sgs()
    terms = backbone.loss_terms(targets)
    for mixin in mixins:
        mixin.configure_losses(backbone, terms, targets)
    loss, _ = total_loss(terms, view, targets)
    loss.backward()
    return view


def test_mixins_resolve_from_names_dicts_and_objects() -> None:
    cls = get_registry().get("backbone", "sgs")
    cfg = cls.Config(mixins=["robust_mapping", {"type": "background_pruning", "threshold": 0.25}])
    assert isinstance(cfg.mixins[0], RobustMappingConfig)
    assert isinstance(cfg.mixins[1], BackgroundPruningConfig) and cfg.mixins[1].threshold == 0.25
    dumped = cfg.model_dump()
    assert dumped["mixins"][1] == {
        "type": "background_pruning",
        "threshold": 0.25,
        "distance": "probability",
        "label": 0,
        "min_age": 0,
    }
    again = cls.Config.model_validate(dumped)
    assert again.mixins == cfg.mixins
    assert cls.Config(mixins=[RobustMappingConfig(tau=0.5)]).mixins[0].tau == 0.5
    with pytest.raises(pydantic.ValidationError, match="no mixin named 'robus_mapping'"):
        cls.Config(mixins=["robus_mapping"])
    with pytest.raises(pydantic.ValidationError, match="twice"):
        cls.Config(mixins=["robust_mapping", "robust_mapping"])
    with pytest.raises(pydantic.ValidationError, match="tau"):
        cls.Config(mixins=[{"type": "robust_mapping", "tau": 2.0}])
    assert cls.Config().mixins == []


def test_mixins_in_the_pipeline_config_backbone_section() -> None:
    from octosplat.config.pipeline import build_pipeline_model

    section = pydantic.TypeAdapter(build_pipeline_model().model_fields["backbone"].annotation)
    cfg = section.validate_python({"type": "sgs", "mixins": ["robust_mapping", "background_pruning"]})
    assert [m.type for m in cfg.mixins] == ["robust_mapping", "background_pruning"]
    backbone = get_registry().build("backbone", cfg)
    assert [type(m) for m in backbone.mixins] == [RobustMapping, BackgroundPruning]


def test_foreground_mask_follows_the_paper() -> None:
    fg = foreground_mask(_targets(), tau=0.4)
    expected_columns = torch.tensor([False, False, True, True, True, True, False, False])
    assert torch.equal(fg[0], expected_columns)
    assert not fg[-1].any(), "pixels without valid depth are not foreground"


def test_robust_mapping_keeps_background_out_of_depth_and_colour() -> None:
    targets = _targets()
    fg = foreground_mask(targets, 0.4)
    robust = _grads([RobustMapping(RobustMappingConfig())], targets, _view())
    assert torch.count_nonzero(robust.rgb.grad[~fg]) == 0
    assert torch.count_nonzero(robust.depth.grad[~fg]) == 0
    assert torch.all(robust.rgb.grad[fg].abs().sum(-1) > 0)
    assert torch.all(robust.depth.grad[fg] != 0)
    vanilla = _grads([], targets, _view())
    background = targets.labels == BG
    assert torch.all(vanilla.rgb.grad[background].abs().sum(-1) > 0)
    assert torch.all(vanilla.depth.grad[background & targets.valid_depth] != 0)


def test_robust_mapping_loss_ignores_changes_at_background_pixels() -> None:
    targets = _targets()
    mixin = RobustMapping(RobustMappingConfig())
    backbone = _sgs()
    a, b = _view(1), _view(1)
    outside = ~foreground_mask(targets, 0.4)
    with torch.no_grad():
        b.rgb[outside] = 1.0
        b.depth[outside] = 3.0
    values = []
    for view in (a, b):
        terms = backbone.loss_terms(targets)
        mixin.configure_losses(backbone, terms, targets)
        values.append({k: terms[k].evaluate(view, targets) for k in ("color", "depth")})
    assert torch.allclose(values[0]["color"], values[1]["color"])
    assert torch.allclose(values[0]["depth"], values[1]["depth"])


@pytest.mark.parametrize("exponent", [2.0, 3.0])
def test_semantic_gradient_scales_with_confidence_to_the_exponent(exponent: float) -> None:
    targets = _targets()
    view = _view()
    with torch.no_grad():  # the same residual everywhere: semantics 0.25 above the target
        view.semantics.copy_(targets.semantics + 0.25)
    mixin = RobustMapping(RobustMappingConfig(confidence_exponent=exponent))
    grad = _grads([mixin], targets, view).semantics.grad[0, :, 0]
    conf = targets.confidence[0]
    labelled = targets.labelled[0]
    # Every labelled pixel (background included) gets a gradient proportional to conf ** exponent.
    ratio = grad[labelled] / conf[labelled] ** exponent
    assert torch.allclose(ratio, ratio[0].expand_as(ratio), rtol=1e-5)
    assert grad[~labelled].abs().max() == 0
    # Absolute scale: lambda_3 * conf^e / (pixels * channels) for a pure L1 term.
    expected = 0.1 * conf[0] ** exponent / (int(targets.labelled.sum()) * 3)
    assert float(grad[0]) == pytest.approx(float(expected), rel=1e-5)


def test_robust_mapping_sets_the_paper_weights() -> None:
    targets = _targets()
    backbone = _sgs()
    terms = backbone.loss_terms(targets)
    assert (terms["color"].weight, terms["depth"].weight, terms["semantic"].weight) == (0.5, 1.0, 0.1)
    RobustMapping(RobustMappingConfig()).configure_losses(backbone, terms, targets)
    assert (terms["depth"].weight, terms["color"].weight, terms["semantic"].weight) == (0.5, 1.0, 0.1)
    assert terms["color"].alpha == 0.8 and terms["semantic"].alpha == 1.0


def test_a_backbone_without_a_named_term_is_an_interface_error() -> None:
    targets = _targets()
    backbone = _sgs()
    terms = backbone.loss_terms(targets)
    del terms["depth"]
    with pytest.raises(PluginError, match="'depth'"):
        RobustMapping(RobustMappingConfig()).configure_losses(backbone, terms, targets)


def test_new_gaussians_start_neutral_only_with_robust_mapping() -> None:
    frame = toy_frames(1, 32, 24)[0]
    vanilla, robust = _sgs(downscale=1), _sgs(downscale=1, mixins=["robust_mapping"])
    vanilla.add_frame(frame)
    robust.add_frame(frame)
    labels = vanilla.store["source_label"]
    assert torch.allclose(vanilla.store["semantics"], DEFAULT_ENCODING.encode(labels))
    assert torch.all(robust.store["semantics"] == 0.5)


def _pruning_case(mixin: dict) -> tuple:
    frame = toy_frames(1, 32, 24)[0]
    backbone = _sgs(downscale=1, mixins=[mixin], pruning={"max_scale_ratio": 100.0})
    backbone.add_frame(frame)
    n = backbone.num_gaussians
    colours = torch.rand(n, 3, generator=torch.Generator().manual_seed(0))
    colours[: n // 3] *= 0.15  # well inside either threshold
    backbone.store.set_values("semantics", colours)
    return backbone, colours


def test_background_pruning_removes_exactly_the_gaussians_near_background_in_probability() -> None:
    backbone, colours = _pruning_case({"type": "background_pruning"})
    n = len(colours)
    probs = DEFAULT_ENCODING.probabilities(colours)
    onehot = torch.zeros_like(probs)
    onehot[:, 0] = 1.0
    distance = (probs - onehot).norm(dim=1) / 2**0.5  # written out: the contract's definition
    assert BackgroundPruningConfig().threshold == 0.3
    expected_left = colours[distance >= 0.3]
    removed = backbone.prune()
    assert removed == int((distance < 0.3).sum()) >= n // 3
    assert torch.equal(backbone.store["semantics"].detach(), expected_left)


def test_background_pruning_semantic_color_is_the_authors_colour_rule() -> None:
    backbone, colours = _pruning_case(
        {"type": "background_pruning", "distance": "semantic_color", "threshold": 0.2}
    )
    distance = colours.clamp(0, 1).norm(dim=1) / 3**0.5
    expected_left = colours[distance >= 0.2]
    removed = backbone.prune()
    assert removed == int((distance < 0.2).sum()) >= len(colours) // 3
    assert torch.equal(backbone.store["semantics"].detach(), expected_left)


def test_background_pruning_semantic_color_needs_colour_semantics() -> None:
    class NoColour:
        name = "probs_only"

    mixin = BackgroundPruning(BackgroundPruningConfig(distance="semantic_color"))
    with pytest.raises(PluginError, match="semantic_color.*probs_only"):
        mixin.attach(NoColour())


def test_background_pruning_min_age_spares_gaussians_of_the_latest_keyframes() -> None:
    frames = toy_frames(3, 32, 24)
    backbone = _sgs(
        downscale=1,
        pruning={"max_scale_ratio": 100.0},
        mixins=[{"type": "background_pruning", "min_age": 2}],
    )
    births = []
    for f in frames:
        before = backbone.num_gaussians
        backbone.add_frame(f)
        births.append(backbone.num_gaussians - before)
    assert all(b > 0 for b in births)
    ages = BackgroundPruning.ages(backbone)
    expected = torch.cat([torch.full((b,), 2 - i) for i, b in enumerate(births)])
    assert torch.equal(ages, expected)
    backbone.store.set_values("semantics", torch.zeros(backbone.num_gaussians, 3))  # all background
    removed = backbone.prune()
    assert removed == births[0]  # only the first keyframe's Gaussians are two keyframes old
    assert bool((backbone.store["birth_frame"] != frames[0].frame_id).all())


def test_background_pruning_min_age_needs_birth_frames() -> None:
    class NoBirths:
        name = "ageless"
        store: dict = {}

    with pytest.raises(PluginError, match="min_age.*ageless"):
        BackgroundPruning(BackgroundPruningConfig(min_age=1)).attach(NoBirths())
    BackgroundPruning(BackgroundPruningConfig(min_age=0)).attach(NoBirths())


def test_background_pruning_threshold_and_label_are_configurable() -> None:
    frame = toy_frames(1, 32, 24)[0]
    backbone = _sgs(
        downscale=1,
        pruning={"max_scale_ratio": 100.0},
        mixins=[{"type": "background_pruning", "label": LEAF, "threshold": 0.3}],
    )
    backbone.add_frame(frame)
    was_leaf = backbone.store["source_label"] == LEAF
    assert was_leaf.any()
    backbone.prune()
    assert not (backbone.store["source_label"] == LEAF).any()
    assert backbone.num_gaussians == int((~was_leaf).sum())
