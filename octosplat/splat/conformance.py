"""A conformance test kit every splatting backbone's tests subclass (built-in or third-party).

Subclass :class:`BackboneConformance` in a pytest module, set ``backbone_name`` and, where the
backbone needs them, override ``config_overrides`` or :meth:`make_frames`::

    from octosplat.splat.conformance import BackboneConformance

    class TestMyBackbone(BackboneConformance):
        backbone_name = "my_backbone"

Each test builds the backbone from the plugin registry exactly as the pipeline does and checks
one promise of the contract: registration and config, smoke mapping, render shapes and ranges,
semantics, bad input, NaN safety, checkpoints that resume identically, PLY export, and the
mixins. The frames come from :mod:`octosplat.splat.toy_scene` (small, so the kit runs in
seconds). This module imports pytest; only tests import it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import torch
from pydantic import BaseModel

from octosplat.core.interfaces import BuildContext
from octosplat.core.types import NUM_CLASSES, Frame, SemanticClass
from octosplat.plugins import get_registry
from octosplat.splat.backbone import BackboneConfig, GaussianBackbone
from octosplat.splat.export import read_gaussian_ply
from octosplat.splat.toy_scene import toy_frames


def _undocumented_fields(model: type[BaseModel], prefix: str = "") -> list[str]:
    out = []
    for name, info in model.model_fields.items():
        if name != "type" and not info.description:
            out.append(prefix + name)
        annotation = info.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            out += _undocumented_fields(annotation, f"{prefix}{name}.")
    return out


def _param_snapshot(backbone: GaussianBackbone) -> dict[str, torch.Tensor]:
    return {name: backbone.store[name].detach().clone() for name in backbone.store}


class BackboneConformance:
    """Tests every Gaussian backbone must pass. Not collected itself (no ``Test`` prefix).

    Attributes:
        backbone_name: registry name of the backbone under test.
        config_overrides: config fields applied to every backbone the kit builds.
        width, height, num_frames: size and count of the toy frames.
        iterations: mapping iterations per frame in the smoke tests.
        device: torch device the backbones are built on (``BuildContext.device``).
    """

    backbone_name: ClassVar[str] = ""
    config_overrides: ClassVar[dict[str, Any]] = {"downscale": 2}
    width: ClassVar[int] = 64
    height: ClassVar[int] = 48
    num_frames: ClassVar[int] = 3
    iterations: ClassVar[int] = 6
    device: ClassVar[str] = "cpu"

    # ------------------------------------------------------------------ helpers to override
    def make_frames(self) -> list[Frame]:
        """The frames the kit maps (default: the toy scene seen from an arc)."""
        return toy_frames(self.num_frames, self.width, self.height, seed=3)

    def backbone_class(self) -> type[GaussianBackbone]:
        """The class registered as ``backbone_name``."""
        return get_registry().get("backbone", self.backbone_name)

    def make_config(self, **overrides: Any) -> BackboneConfig:
        """A validated config: ``config_overrides``, then ``overrides``."""
        return self.backbone_class().Config(**{**self.config_overrides, **overrides})

    def make_backbone(self, seed: int = 0, **overrides: Any) -> GaussianBackbone:
        """A backbone built as the pipeline builds it: ``cls(config, context)``."""
        context = BuildContext(seed=seed, device=self.device)
        return self.backbone_class()(self.make_config(**overrides), context)

    def mapped(self, backbone: GaussianBackbone, frames: list[Frame] | None = None) -> GaussianBackbone:
        """``backbone`` after adding ``frames`` with ``iterations`` mapping steps each."""
        for frame in frames if frames is not None else self.make_frames():
            backbone.add_frame(frame)
            backbone.optimize(self.iterations)
        return backbone

    @pytest.fixture(scope="class")
    @classmethod
    def frames(cls) -> list[Frame]:
        return cls.make_frames(cls)

    # ------------------------------------------------------------------ registration, config
    def test_registered_through_entry_points(self) -> None:
        cls = self.backbone_class()
        assert issubclass(cls, GaussianBackbone)
        assert cls.name == self.backbone_name
        assert issubclass(cls.Config, BackboneConfig)
        assert cls.Config().type == self.backbone_name

    def test_config_fields_are_documented_with_defaults(self) -> None:
        cls = self.backbone_class()
        schema = cls.Config.model_json_schema()
        assert schema["properties"]["type"]["default"] == self.backbone_name
        undocumented = _undocumented_fields(cls.Config)
        assert not undocumented, f"config fields without a description: {undocumented}"
        with pytest.raises(Exception, match="iterationz"):
            cls.Config(iterationz=3)

    # ------------------------------------------------------------------ mapping
    def test_smoke_mapping(self, frames: list[Frame]) -> None:
        backbone = self.make_backbone()
        added = backbone.add_frame(frames[0])
        assert added > 0 and backbone.num_gaussians == added
        stats = backbone.optimize(self.iterations)
        assert stats["iterations"] == self.iterations
        assert math.isfinite(stats["loss"])
        for name in ("loss/color", "loss/depth", "loss/semantic"):
            assert name in stats and math.isfinite(stats[name])
        assert len(backbone.points()) == backbone.num_gaussians
        memory = backbone.memory_bytes()
        assert memory["gaussians"] > 0 and memory["keyframes"] > 0

    def test_render_shapes_and_ranges(self, frames: list[Frame]) -> None:
        backbone = self.mapped(self.make_backbone(), frames[:1])
        for width, height in ((self.width, self.height), (self.width // 2 + 3, self.height // 2 + 1)):
            intr = frames[0].intrinsics.scaled(width, height)
            out = backbone.render(intr, frames[0].T_world_cam)
            assert out.rgb.shape == (height, width, 3) and out.rgb.dtype == np.float32
            assert out.depth.shape == (height, width) and out.depth.dtype == np.float32
            assert out.alpha.shape == (height, width) and out.alpha.dtype == np.float32
            assert out.semantics.shape == (height, width, NUM_CLASSES) and out.semantics.dtype == np.float32
            for image in (out.rgb, out.depth, out.alpha, out.semantics):
                assert np.all(np.isfinite(image))
            assert out.rgb.min() >= 0.0 and out.rgb.max() <= 1.0
            assert out.alpha.min() >= 0.0 and out.alpha.max() <= 1.0
            assert np.allclose(out.semantics.sum(-1), 1.0, atol=1e-4)
            assert out.depth.min() >= 0.0 and out.alpha.max() > 0.5
            covered = out.alpha > 0.5
            assert np.all(out.depth[covered] > 0.0)

    def test_rendered_depth_matches_observation(self, frames: list[Frame]) -> None:
        backbone = self.mapped(self.make_backbone(), frames[:1])
        out = backbone.render(frames[0].intrinsics, frames[0].T_world_cam)
        gt = frames[0].depth
        ok = (out.alpha > 0.9) & frames[0].valid_depth_mask(backbone.config.max_range)
        assert ok.mean() > 0.05
        assert float(np.median(np.abs(out.depth[ok] - gt[ok]))) < 0.02

    def test_semantic_probs_and_points_by_label(self, frames: list[Frame]) -> None:
        backbone = self.mapped(self.make_backbone(), frames[:1])
        probs = backbone.semantic_probs()
        assert tuple(probs.shape) == (backbone.num_gaussians, NUM_CLASSES)
        assert torch.allclose(probs.sum(1), torch.ones_like(probs[:, 0]), atol=1e-5)
        per_label = [len(backbone.points(int(c))) for c in SemanticClass]
        assert sum(per_label) == backbone.num_gaussians
        distance = backbone.semantic_distance(int(SemanticClass.BACKGROUND))
        assert tuple(distance.shape) == (backbone.num_gaussians,)
        assert float(distance.min()) >= 0.0 and float(distance.max()) <= 1.0

    def test_frame_without_valid_depth_adds_nothing(self, frames: list[Frame]) -> None:
        backbone = self.make_backbone()
        empty = dataclasses.replace(frames[0], depth=np.full_like(frames[0].depth, np.nan))
        assert backbone.add_frame(empty) == 0
        assert backbone.num_gaussians == 0 and backbone.stats.frames_without_depth == 1
        assert backbone.optimize(3)["iterations"] == 0
        far = dataclasses.replace(frames[0], depth=np.full_like(frames[0].depth, 50.0))
        assert backbone.add_frame(far) == 0

    def test_bad_pixels_never_put_nan_into_the_map(self, frames: list[Frame]) -> None:
        frame = frames[0]
        depth = frame.depth.copy()
        depth[::3, ::2] = np.nan
        depth[1::4, 1::3] = np.inf
        depth[2::5] = -1.0
        bad = dataclasses.replace(frame, depth=depth)
        backbone = self.make_backbone(debug=True)
        backbone.add_frame(bad)
        backbone.optimize(self.iterations)
        assert backbone.store.nonfinite_fields() == []
        out = backbone.render(frame.intrinsics, frame.T_world_cam)
        assert all(np.all(np.isfinite(x)) for x in (out.rgb, out.depth, out.alpha, out.semantics))

    def test_non_finite_loss_skips_the_step(
        self, frames: list[Frame], monkeypatch: pytest.MonkeyPatch
    ) -> None:
        backbone = self.make_backbone(pruning={"start_after": 10**6, "stop_after": 10**6})
        backbone.add_frame(frames[0])
        before = _param_snapshot(backbone)
        original = backbone.render_view

        def poisoned(camera):
            view = original(camera)
            view.rgb = view.rgb * float("nan")
            return view

        monkeypatch.setattr(backbone, "render_view", poisoned)
        stats = backbone.optimize(2)
        assert stats["skipped"] == 2 and stats["iterations"] == 0
        after = _param_snapshot(backbone)
        assert all(torch.equal(before[k], after[k]) for k in before)

    # ------------------------------------------------------------------ state, export
    def test_state_round_trip_continues_identically(self, frames: list[Frame]) -> None:
        first = self.make_backbone(seed=7)
        first.add_frame(frames[0])
        first.optimize(self.iterations)
        first.add_frame(frames[1])
        first.optimize(2)
        state = first.state_dict()
        second = self.make_backbone(seed=99)
        second.load_state_dict(state)
        for backbone in (first, second):
            backbone.optimize(self.iterations - 2)
            backbone.add_frame(frames[2])
            backbone.optimize(self.iterations)
        a, b = _param_snapshot(first), _param_snapshot(second)
        assert first.num_gaussians == second.num_gaussians
        for name in a:
            assert torch.allclose(a[name].double(), b[name].double(), rtol=1e-5, atol=1e-6), name

    def test_state_is_plain_data(self, frames: list[Frame]) -> None:
        state = self.mapped(self.make_backbone(), frames[:1]).state_dict()

        def check(node: Any, path: str) -> None:
            if isinstance(node, dict):
                for k, v in node.items():
                    assert isinstance(k, str), f"{path}: key {k!r}"
                    check(v, f"{path}.{k}")
            elif isinstance(node, (list, tuple)):
                for i, v in enumerate(node):
                    check(v, f"{path}[{i}]")
            elif isinstance(node, torch.Tensor):
                assert node.device.type == "cpu", path
            else:
                assert node is None or isinstance(node, (bool, int, float, str, np.ndarray)), (
                    f"{path}: {type(node)}"
                )

        check(state, "state")

    def test_ply_round_trip(self, frames: list[Frame], tmp_path: Path) -> None:
        backbone = self.mapped(self.make_backbone(), frames[:1])
        path = backbone.export_ply(tmp_path / "map.ply")
        ply = read_gaussian_ply(path)
        assert len(ply.means) == backbone.num_gaussians
        assert np.allclose(ply.means, backbone.points(), atol=1e-6)
        assert ply.log_scales.shape == (backbone.num_gaussians, 3)
        assert np.all(np.isfinite(ply.quats)) and np.all(np.linalg.norm(ply.quats, axis=1) > 0)
        assert np.all((ply.opacities > 0) & (ply.opacities < 1))
        assert ply.f_rest.shape == (backbone.num_gaussians, 45)

    # ------------------------------------------------------------------ mixins
    def test_mixins_compose_from_names(self, frames: list[Frame]) -> None:
        backbone = self.make_backbone(mixins=["robust_mapping", "background_pruning"])
        assert [m.name for m in backbone.mixins] == ["robust_mapping", "background_pruning"]
        backbone.add_frame(frames[0])
        semantics = backbone.store[backbone.semantic_key].detach()
        neutral = backbone.neutral_semantics(len(semantics)).to(semantics)
        assert torch.equal(semantics, neutral), "robust mapping starts new Gaussians neutral"
        stats = backbone.optimize(self.iterations)
        assert math.isfinite(stats["loss"])

    def test_background_pruning_removes_what_is_near_the_background(self, frames: list[Frame]) -> None:
        backbone = self.mapped(self.make_backbone(mixins=["background_pruning"]), frames[:1])
        threshold = backbone.mixins[0].config.threshold
        background = int(SemanticClass.BACKGROUND)
        expected = (backbone.semantic_distance(background) < threshold) | backbone.standard_prune_mask()
        assert backbone.prune() == int(expected.sum())
        assert backbone.num_gaussians == len(expected) - int(expected.sum())
        assert not bool((backbone.semantic_distance(background) < threshold).any())

    def test_remove_gaussians_keeps_fields_aligned(self, frames: list[Frame]) -> None:
        backbone = self.mapped(self.make_backbone(), frames[:1])
        n = backbone.num_gaussians
        mask = torch.zeros(n, dtype=torch.bool, device=backbone.store.device)
        mask[::2] = True
        keep_means = backbone.store["means"].detach()[~mask].clone()
        assert backbone.remove_gaussians(mask) == int(mask.sum())
        assert all(backbone.store[k].shape[0] == n - int(mask.sum()) for k in backbone.store)
        assert torch.equal(backbone.store["means"].detach(), keep_means)
        assert math.isfinite(backbone.optimize(2)["loss"])
