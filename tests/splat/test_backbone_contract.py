"""The backbone contract: non-per-Gaussian parameters, the depth convention, the module layout,
and the conformance kit passing a backbone with a learned decoder and failing broken ones."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import ClassVar, Literal

import pytest
import torch
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.plugins import get_registry
from octosplat.splat import conformance
from octosplat.splat.backbone import GaussianBackbone
from octosplat.splat.contract import MixinHost, RenderedView, expected_depth
from octosplat.splat.store import FieldSpec
from octosplat.splat.toy_scene import toy_frames

SGS = get_registry().get("backbone", "sgs")
ROOT = Path(__file__).parents[2]


class DecoderSGS(SGS):
    """SGS whose rendered and per-Gaussian semantic colours pass through a learned 3x3 linear
    decoder (GS3LAM-style), identity at the start so neutral colours stay uniform."""

    name: ClassVar[str] = "sgs_decoder"

    class Config(SGS.Config):
        type: Literal["sgs_decoder"] = "sgs_decoder"
        decoder_lr: float = Field(5e-3, ge=0.0, description="Adam learning rate of the decoder.")

    def __init__(self, config, context=None) -> None:
        super().__init__(config, context)
        self.decoder = torch.nn.Linear(3, 3).to(self.device)
        with torch.no_grad():
            self.decoder.weight.copy_(torch.eye(3))
            self.decoder.bias.zero_()

    def extra_parameters(self):
        return {"decoder": (self.decoder, self.config.decoder_lr)}

    def render_view(self, camera):
        view = super().render_view(camera)
        view.semantics = self.decoder(view.semantics)
        return view

    def _decoded(self) -> torch.Tensor:
        with torch.no_grad():
            return self.decoder(self.store["semantics"])

    def semantic_probs(self):
        return self.encoding.probabilities(self._decoded())


class TestDecoderConformance(conformance.BackboneConformance):
    backbone_name = "sgs_decoder"

    def backbone_class(self):
        return DecoderSGS


# ----------------------------------------------------------------------------- broken backbones


class UnrenderedField(SGS):
    """Declares a trainable field that the render never reads."""

    name: ClassVar[str] = "sgs"

    def fields(self):
        return {**super().fields(), "roughness": FieldSpec((), lr=1e-3)}

    def initial_rows(self, keyframe, pixels):
        return {**super().initial_rows(keyframe, pixels), "roughness": torch.zeros(len(pixels))}


class FrozenSemantics(SGS):
    """Renders detached semantics: they never learn."""

    name: ClassVar[str] = "sgs"

    def render_view(self, camera):
        view = super().render_view(camera)
        view.semantics = view.semantics.detach()
        return view


class PrunesTooMuch(SGS):
    """Removes the newest Gaussian along with every pruning mask."""

    name: ClassVar[str] = "sgs"

    def remove_gaussians(self, mask):
        mask = mask.clone()
        mask[-1] = True
        return super().remove_gaussians(mask)


class ForgetsDecoder(DecoderSGS):
    """Re-initialises its decoder after loading a checkpoint."""

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.decoder.reset_parameters()


class NonUniformNeutral(SGS):
    """Neutral semantics that lean towards fruit."""

    name: ClassVar[str] = "sgs"

    def neutral_semantics(self, n):
        out = super().neutral_semantics(n)
        out[:, 0] = 0.7
        return out


def _kit(cls: type[GaussianBackbone], name: str | None = None) -> conformance.BackboneConformance:
    body = {"backbone_name": name or cls.name, "backbone_class": lambda self: cls}
    return type(f"Kit{cls.__name__}", (conformance.BackboneConformance,), body)()


@pytest.mark.parametrize(
    ("broken", "check", "message"),
    [
        (UnrenderedField, "test_every_trainable_tensor_receives_a_gradient", "roughness"),
        (FrozenSemantics, "test_semantics_move_with_the_mixins", "moved"),
        (PrunesTooMuch, "test_pruning_removes_only_what_the_rules_select", "removed"),
        (ForgetsDecoder, "test_state_round_trip_continues_identically", "extra.decoder"),
        (NonUniformNeutral, "test_semantic_contract", "uniform"),
    ],
)
def test_the_kit_fails_a_broken_backbone(broken, check, message) -> None:
    kit = _kit(broken)
    with pytest.raises(conformance.ConformanceError, match=message):
        conformance.conformance_checks(kit)[check]()
    base = SGS if broken is not ForgetsDecoder else DecoderSGS
    conformance.conformance_checks(_kit(base))[check]()  # the sound backbone passes the same check


def test_run_conformance_reports_each_failing_check() -> None:
    failures = conformance.run_conformance(_kit(PrunesTooMuch))
    assert "test_pruning_removes_only_what_the_rules_select" in failures
    assert "test_smoke_mapping" not in failures


def test_the_kit_imports_no_pytest() -> None:
    tree = ast.parse((ROOT / "octosplat" / "splat" / "conformance.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "pytest" not in imported


# ----------------------------------------------------------------------------- extra parameters


def _decoder(**fields) -> DecoderSGS:
    return DecoderSGS(DecoderSGS.Config(downscale=2, **fields))


def test_extra_parameters_receive_gradients_and_step_with_the_gaussians() -> None:
    frames = toy_frames(2, 64, 48, seed=3)
    backbone = _decoder()
    backbone.add_frame(frames[0])
    before = backbone.decoder.weight.detach().clone()
    loss, _ = backbone.mapping_loss(0)
    loss.backward()
    assert backbone.decoder.weight.grad is not None and bool((backbone.decoder.weight.grad != 0).any())
    backbone.zero_grad()
    assert backbone.decoder.weight.grad is None and backbone.store["semantics"].grad is None
    stats = backbone.optimize(3)
    assert stats["iterations"] == 3
    assert not torch.equal(backbone.decoder.weight.detach(), before)
    assert backbone.decoder.weight.grad is None, "zero-grad'ed after each step"
    assert "extra.decoder" in backbone.trainable_parameters()
    assert backbone.memory_bytes()["extra"] > 0


def test_extra_adam_state_restarts_with_the_gaussians() -> None:
    frames = toy_frames(2, 64, 48, seed=3)
    for reset in (True, False):
        backbone = _decoder(reset_optimizer_every_frame=reset)
        backbone.add_frame(frames[0])
        backbone.optimize(2)
        backbone.add_frame(frames[1])
        extra_state = backbone._extra_optimizer.state
        store_state = backbone.store.optimizer.state
        assert (len(extra_state) == 0) == reset and (len(store_state) == 0) == reset


def test_extra_parameters_round_trip_a_checkpoint() -> None:
    frames = toy_frames(3, 64, 48, seed=3)
    first = _decoder()
    first.add_frame(frames[0])
    first.optimize(4)
    state = first.state_dict()
    saved = state["extra"]["decoder"]
    assert [tuple(v.shape) for v in saved["values"]] == [(3, 3), (3,)]
    assert saved["lr"] == 5e-3 and all(s["exp_avg"].abs().sum() > 0 for s in saved["adam"])
    torch.manual_seed(123)
    second = _decoder()
    second.decoder.reset_parameters()
    second.load_state_dict(state)
    assert torch.equal(second.decoder.weight, first.decoder.weight)
    assert torch.equal(second.decoder.bias, first.decoder.bias)
    moments = [second._extra_optimizer.state[p]["exp_avg"] for p in second.decoder.parameters()]
    assert all(torch.equal(m, s["exp_avg"]) for m, s in zip(moments, saved["adam"], strict=True))
    for backbone in (first, second):
        backbone.add_frame(frames[1])
        backbone.optimize(3)
    assert torch.allclose(first.decoder.weight, second.decoder.weight, atol=1e-7)
    plain = SGS(SGS.Config())
    with pytest.raises(ValidationError, match="state.extra"):
        plain.load_state_dict({**state, "backbone": "sgs"})
    assert plain.num_gaussians == 0, "a rejected state changes nothing"


def test_a_backbone_without_extra_parameters_saves_none() -> None:
    backbone = SGS(SGS.Config(downscale=2))
    backbone.add_frame(toy_frames(1, 64, 48, seed=3)[0])
    backbone.optimize(2)
    assert backbone.state_dict()["extra"] == {} and backbone._extra_optimizer is None
    assert set(backbone.trainable_parameters()) == set(backbone.store.parameter_names)


def test_malformed_extra_parameters_name_the_entry() -> None:
    class Bad(SGS):
        def extra_parameters(self):
            return {"decoder": (torch.zeros(3), 1e-3)}

    backbone = Bad(SGS.Config(downscale=2))
    with pytest.raises(ValidationError, match=r"extra_parameters\.decoder"):
        backbone.add_frame(toy_frames(1, 64, 48, seed=3)[0])


# ----------------------------------------------------------------------------- depth convention


def _view(depth: torch.Tensor, alpha: torch.Tensor) -> RenderedView:
    h, w = depth.shape
    return RenderedView(rgb=torch.zeros(h, w, 3), depth=depth, alpha=alpha, semantics=torch.zeros(h, w, 3))


def test_expected_depth_of_both_conventions() -> None:
    alpha = torch.tensor([[1.0, 0.5, 0.0005]])
    accumulated = torch.tensor([[0.6, 0.3, 0.0003]])
    assert torch.equal(
        expected_depth(_view(accumulated, alpha), "accumulated"), torch.tensor([[0.6, 0.6, 0.0]])
    )
    expected = torch.tensor([[0.6, 0.6, 0.6]])
    assert torch.equal(expected_depth(_view(expected, alpha), "expected"), torch.tensor([[0.6, 0.6, 0.0]]))
    with pytest.raises(ValidationError, match="depth_convention"):
        expected_depth(_view(expected, alpha), "median")


def test_a_backbone_declares_a_known_depth_convention() -> None:
    assert SGS.depth_convention == "accumulated"
    with pytest.raises(ValidationError, match="depth_convention"):

        class Median(SGS):
            depth_convention = "median"


class ExpectedSGS(SGS):
    """SGS rendering (and supervising) the expected depth."""

    depth_convention = "expected"

    def render_view(self, camera):
        view = super().render_view(camera)
        view.depth = view.depth / view.alpha.clamp(min=1e-3)
        return view


def test_densification_and_render_read_the_declared_convention() -> None:
    """The same Gaussians, one backbone supervising the accumulated depth, one the expected
    depth, and measurements 10 cm in front of the map. Densification compares the depth in the
    declared convention (as the depth loss does): the accumulated depth of a partly covered
    pixel lies in front of the surface, so the accumulated backbone adds a strict subset of the
    expected one's pixels; rendering converts both to the same expected depth."""
    frame = toy_frames(1, 64, 48, seed=3)[0]
    masks, depths = {}, {}
    for cls in (SGS, ExpectedSGS):
        backbone = cls(cls.Config(downscale=2, densify={"silhouette_threshold": 0.0}))
        backbone.add_frame(frame)
        targets = backbone.mapping_targets(0)
        targets.depth = targets.depth - 0.1
        view = backbone.render_view(backbone.keyframes[0].camera)
        error = backbone.config.densify.depth_error
        behind = (view.depth > targets.depth) & ((view.depth - targets.depth).abs() > error)
        masks[cls] = backbone.new_gaussian_mask(backbone.keyframes[0], targets)
        assert torch.equal(masks[cls], targets.valid_depth & behind)
        depths[cls] = backbone.rendered_depth(view)
    assert bool((masks[SGS] <= masks[ExpectedSGS]).all())
    assert int(masks[ExpectedSGS].sum()) > int(masks[SGS].sum()) > 0
    assert torch.allclose(depths[SGS], depths[ExpectedSGS], atol=1e-5)


# ----------------------------------------------------------------------------- the module layout


def _imports(module: str) -> set[str]:
    tree = ast.parse((ROOT / Path(*module.split("."))).with_suffix(".py").read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def test_backbone_and_mixins_meet_only_in_the_contract() -> None:
    backbone, mixins = _imports("octosplat.splat.backbone"), _imports("octosplat.splat.mixins")
    assert "octosplat.splat.mixins" not in backbone and "octosplat.splat.backbone" not in mixins
    assert "octosplat.splat.contract" in backbone and "octosplat.splat.contract" in mixins
    contract = _imports("octosplat.splat.contract")
    assert not contract & {"octosplat.splat.backbone", "octosplat.splat.mixins"}


def test_gaussian_backbones_are_mixin_hosts() -> None:
    backbone = SGS(SGS.Config())
    assert isinstance(backbone, MixinHost)
    assert backbone.mixin_names == []
