"""A conformance kit every splatting backbone is checked with (built-in or third-party).

Two ways to run it, neither needing anything beyond OctoSplat itself (pytest is optional):

* from the command line, for a registered backbone::

      python -m octosplat.splat.conformance my_backbone

  runs every check, prints one line per check and exits with status 1 when one fails;
* in a pytest module, subclass :class:`BackboneConformance` and set ``backbone_name`` (and,
  where the backbone needs them, ``config_overrides`` or :meth:`~BackboneConformance.make_frames`)::

      from octosplat.splat.conformance import BackboneConformance

      class TestMyBackbone(BackboneConformance):
          backbone_name = "my_backbone"

Each ``test_*`` method builds the backbone from the plugin registry exactly as the pipeline does
(override :meth:`~BackboneConformance.backbone_class` to check an unregistered class) and
checks one promise of the contract: registration and config, smoke mapping, render shapes and
ranges, the semantic contract in numbers, gradients reaching every trainable tensor, bad input,
NaN safety, checkpoints that resume identically (non-per-Gaussian parameters included), PLY
export, and the mixins (semantics that move, pruning that removes exactly what its rules
select). The ``check_*`` functions are the checks themselves; each raises
:class:`ConformanceError` naming what is wrong. The frames come from
:mod:`octosplat.splat.toy_scene` (small, so the kit runs in seconds).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from pydantic import BaseModel

from octosplat.core.interfaces import UNCERTAIN_CLASS, BuildContext
from octosplat.core.types import NUM_CLASSES, Frame, SemanticClass
from octosplat.plugins import get_registry
from octosplat.splat.backbone import BackboneConfig, GaussianBackbone
from octosplat.splat.contract import check_class_probabilities, probability_distance
from octosplat.splat.export import read_gaussian_ply
from octosplat.splat.toy_scene import toy_frames

NO_PRUNING = {"start_after": 10**6, "stop_after": 10**6}
"""A ``pruning`` override that never prunes during :meth:`GaussianBackbone.optimize`."""


class ConformanceError(AssertionError):
    """A backbone broke a promise of the contract (the message says which)."""


def _require(condition: Any, message: str) -> None:
    if not condition:
        raise ConformanceError(message)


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


def _trainable_snapshot(backbone: GaussianBackbone) -> dict[str, list[torch.Tensor]]:
    return {k: [p.detach().clone() for p in v] for k, v in backbone.trainable_parameters().items()}


# ----------------------------------------------------------------------------- the checks


def check_trainable_parameters_receive_gradients(backbone: GaussianBackbone, frame: Frame) -> None:
    """One mapping loss on ``frame`` must give every trainable tensor a non-zero gradient: each
    trainable store field and each of :meth:`GaussianBackbone.extra_parameters`.

    Raises:
        ConformanceError: naming the tensors without a gradient (detached, or never rendered).
    """
    _require(backbone.add_frame(frame) > 0, f"{backbone.name}: the frame added no Gaussians")
    backbone.zero_grad()
    loss, _ = backbone.mapping_loss(len(backbone.keyframes) - 1)
    _require(loss.requires_grad, f"{backbone.name}: the mapping loss does not depend on any parameter")
    loss.backward()
    missing = []
    for name, params in backbone.trainable_parameters().items():
        for i, p in enumerate(params):
            if p.grad is None or not bool((p.grad != 0).any()):
                missing.append(name if len(params) == 1 else f"{name}[{i}]")
    backbone.zero_grad()
    _require(not missing, f"{backbone.name}: no gradient reaches the trainable tensors {missing}")


def rendered_label_agreement(backbone: GaussianBackbone, frame: Frame) -> float:
    """Mean rendered probability of each labelled, covered pixel's own label in ``frame``."""
    _require(frame.labels is not None, "the kit's frames need labels (Frame.labels)")
    out = backbone.render(frame.intrinsics, frame.T_world_cam)
    labels = np.asarray(frame.labels)
    ok = (labels >= 0) & (out.alpha > 0.5)
    if not ok.any():
        return float("nan")
    probs = np.take_along_axis(out.semantics, np.clip(labels, 0, None)[..., None], axis=-1)[..., 0]
    return float(probs[ok].mean())


def check_semantics_move(
    backbone: GaussianBackbone, frame: Frame, iterations: int, min_change: float = 1e-3
) -> tuple[float, float]:
    """Mapping ``frame`` for ``iterations`` steps must move the Gaussians' class probabilities
    measurably (mean L1 change per Gaussian at least ``min_change``) and towards the labels
    (the rendered probability of the observed labels grows). Build ``backbone`` with the
    mixins under test and without pruning (:data:`NO_PRUNING`), so rows stay aligned.

    Returns:
        (mean L1 change of ``semantic_probs`` rows, gain in rendered label probability).

    Raises:
        ConformanceError: when the semantics do not move, or move away from the labels.
    """
    _require(backbone.add_frame(frame) > 0, f"{backbone.name}: the frame added no Gaussians")
    before = backbone.semantic_probs().detach().double().clone()
    agreement = rendered_label_agreement(backbone, frame)
    stats = backbone.optimize(iterations)
    _require(stats["iterations"] == iterations, f"{backbone.name}: only {stats['iterations']} steps ran")
    after = backbone.semantic_probs().detach().double()
    _require(
        after.shape == before.shape,
        f"{backbone.name}: {tuple(before.shape)} -> {tuple(after.shape)} rows changed without pruning",
    )
    change = float((after - before).abs().sum(dim=1).mean())
    gain = rendered_label_agreement(backbone, frame) - agreement
    _require(
        change >= min_change,
        f"{backbone.name}: semantic_probs moved {change:.3g} per Gaussian in {iterations} steps "
        f"(at least {min_change} expected); do the semantics receive gradients and an optimiser?",
    )
    _require(gain > 0, f"{backbone.name}: rendered semantics moved away from the labels ({gain:+.3g})")
    return change, gain


def check_pruning_removes_only_selected(backbone: GaussianBackbone) -> int:
    """One :meth:`GaussianBackbone.prune` must remove exactly the rows its rules select (the
    backbone's :meth:`~GaussianBackbone.standard_prune_mask` OR every mixin's mask, computed
    beforehand) and keep every other row of every field, in order.

    Returns:
        The number of rows removed.

    Raises:
        ConformanceError: when it removes other rows, or keeps selected ones.
    """
    with torch.no_grad():
        selected = backbone.standard_prune_mask().clone()
        for mixin in backbone.mixins:
            extra = mixin.prune_mask(backbone)
            if extra is not None:
                selected = selected | extra
    n = backbone.num_gaussians
    _require(
        selected.dtype == torch.bool and tuple(selected.shape) == (n,),
        f"{backbone.name}: prune masks must be [N] bool, got {selected.dtype} {tuple(selected.shape)}",
    )
    expected = {name: backbone.store[name].detach()[~selected].clone() for name in backbone.store}
    removed = backbone.prune()
    count = int(selected.sum())
    _require(removed == count, f"{backbone.name}: prune() removed {removed} rows, its rules select {count}")
    for name, rows in expected.items():
        kept = backbone.store[name].detach()
        _require(
            kept.shape == rows.shape and torch.equal(kept, rows),
            f"{backbone.name}: after pruning, field {name!r} does not hold exactly the unselected rows",
        )
    return removed


def check_state_round_trip(
    make_backbone: Callable[[int], GaussianBackbone], frames: list[Frame], iterations: int
) -> None:
    """A map saved mid-run and loaded into a backbone built with another seed must hold the same
    values (per-Gaussian fields and extra parameters, with their Adam state) and continue
    identically: two more frames' mapping gives the same tensors on both.

    Args:
        make_backbone: builds a fresh backbone from a seed.
        frames: at least three frames.
        iterations: mapping steps per frame (at least 3).

    Raises:
        ConformanceError: naming the first tensor that differs.
    """
    _require(len(frames) >= 3 and iterations >= 3, "check_state_round_trip needs 3 frames and 3 steps")
    first = make_backbone(7)
    first.add_frame(frames[0])
    first.optimize(iterations)
    first.add_frame(frames[1])
    first.optimize(2)
    state = first.state_dict()
    second = make_backbone(99)
    second.load_state_dict(state)
    a, b = _trainable_snapshot(first), _trainable_snapshot(second)
    _require(
        sorted(a) == sorted(b), f"{first.name}: trainable tensors {sorted(a)} vs {sorted(b)} after loading"
    )
    for name in a:
        same = all(torch.equal(x.cpu(), y.cpu()) for x, y in zip(a[name], b[name], strict=True))
        _require(same, f"{first.name}: {name!r} differs right after load_state_dict")
    for backbone in (first, second):
        backbone.optimize(iterations - 2)
        backbone.add_frame(frames[2])
        backbone.optimize(iterations)
    _require(
        first.num_gaussians == second.num_gaussians,
        f"{first.name}: {first.num_gaussians} vs {second.num_gaussians} Gaussians after resuming",
    )
    a, b = _param_snapshot(first), _param_snapshot(second)
    for name in a:
        _require(
            torch.allclose(a[name].double(), b[name].double(), rtol=1e-5, atol=1e-6),
            f"{first.name}: field {name!r} differs after resuming from a checkpoint",
        )
    a, b = _trainable_snapshot(first), _trainable_snapshot(second)
    for name in a:
        same = all(
            torch.allclose(x.double().cpu(), y.double().cpu(), rtol=1e-5, atol=1e-6)
            for x, y in zip(a[name], b[name], strict=True)
        )
        _require(same, f"{first.name}: {name!r} differs after resuming from a checkpoint")


def check_semantic_contract(backbone: GaussianBackbone, frame: Frame) -> None:
    """The semantic contract in numbers on a freshly mapped ``frame``: ``semantic_probs()`` is
    [N, C] with rows summing to 1; ``class_labels()`` is the class rule (likeliest class above
    ``class_rule.min_probability``, else -1); ``semantic_distance`` lies in [0, 1];
    ``neutral_semantics(n)`` gives uniform probabilities (1/C), hence uncertain classes.

    Raises:
        ConformanceError: naming the broken promise.
    """
    _require(backbone.add_frame(frame) > 0, f"{backbone.name}: the frame added no Gaussians")
    n = backbone.num_gaussians
    probs = backbone.semantic_probs()
    try:
        check_class_probabilities(probs, n, NUM_CLASSES)
    except Exception as e:
        raise ConformanceError(f"{backbone.name}: {e}") from None
    p, likeliest = probs.max(dim=1)
    rule = torch.where(p > backbone.config.class_rule.min_probability, likeliest, UNCERTAIN_CLASS)
    labels = torch.as_tensor(backbone.class_labels())
    _require(
        torch.equal(labels.cpu(), rule.cpu()),
        f"{backbone.name}: class_labels() is not the class rule on semantic_probs()",
    )
    for label in range(NUM_CLASSES):
        d = backbone.semantic_distance(label)
        _require(
            tuple(d.shape) == (n,), f"{backbone.name}: semantic_distance({label}) shape {tuple(d.shape)}"
        )
        _require(
            float(d.min()) >= 0.0 and float(d.max()) <= 1.0,
            f"{backbone.name}: semantic_distance({label}) leaves [0, 1]",
        )
        _require(
            torch.allclose(d, probability_distance(probs, label), atol=1e-5),
            f"{backbone.name}: semantic_distance({label}) is not the contract's probability distance "
            "(L2 to the one-hot over sqrt(2)); change semantic_probs() instead",
        )
    neutral = backbone.neutral_semantics(n)
    backbone.store.set_values(backbone.semantic_key, neutral)
    uniform = backbone.semantic_probs()
    worst = float((uniform - 1.0 / NUM_CLASSES).abs().max())
    _require(
        worst < 1e-4, f"{backbone.name}: neutral_semantics() are {worst:.3g} away from uniform probabilities"
    )
    _require(
        bool((torch.as_tensor(backbone.class_labels()) == UNCERTAIN_CLASS).all()),
        f"{backbone.name}: Gaussians with neutral semantics must be uncertain (class -1)",
    )


# ----------------------------------------------------------------------------- the kit


class BackboneConformance:
    """Tests every Gaussian backbone must pass. Not collected itself (no ``Test`` prefix).

    Attributes:
        backbone_name: registry name of the backbone under test.
        config_overrides: config fields applied to every backbone the kit builds.
        width, height, num_frames: size and count of the toy frames.
        iterations: mapping iterations per frame in the smoke tests.
        semantic_iterations: mapping iterations within which the semantics must move.
        min_semantic_change: how far (mean L1 per Gaussian) they must move in that many.
        device: torch device the backbones are built on (``BuildContext.device``).
    """

    backbone_name: ClassVar[str] = ""
    config_overrides: ClassVar[dict[str, Any]] = {"downscale": 2}
    width: ClassVar[int] = 64
    height: ClassVar[int] = 48
    num_frames: ClassVar[int] = 3
    iterations: ClassVar[int] = 6
    semantic_iterations: ClassVar[int] = 10
    min_semantic_change: ClassVar[float] = 0.01
    device: ClassVar[str] = "cpu"
    _frames_cache: ClassVar[dict[type, list[Frame]]] = {}

    # ------------------------------------------------------------------ helpers to override
    def make_frames(self) -> list[Frame]:
        """The frames the kit maps (default: the toy scene seen from an arc)."""
        return toy_frames(self.num_frames, self.width, self.height, seed=3)

    def frames(self) -> list[Frame]:
        """:meth:`make_frames`, made once per kit class."""
        cache = BackboneConformance._frames_cache
        if type(self) not in cache:
            cache[type(self)] = self.make_frames()
        return cache[type(self)]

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
        for frame in frames if frames is not None else self.frames():
            backbone.add_frame(frame)
            backbone.optimize(self.iterations)
        return backbone

    # ------------------------------------------------------------------ registration, config
    def test_registered_through_entry_points(self) -> None:
        cls = self.backbone_class()
        _require(issubclass(cls, GaussianBackbone), f"{cls.__qualname__} is not a GaussianBackbone")
        _require(cls.name == self.backbone_name, f"name {cls.name!r}, registered as {self.backbone_name!r}")
        _require(issubclass(cls.Config, BackboneConfig), f"{cls.__qualname__}.Config is not a BackboneConfig")
        _require(cls.Config().type == self.backbone_name, f"Config().type is {cls.Config().type!r}")

    def test_config_fields_are_documented_with_defaults(self) -> None:
        cls = self.backbone_class()
        schema = cls.Config.model_json_schema()
        _require(schema["properties"]["type"]["default"] == self.backbone_name, "type has no default")
        undocumented = _undocumented_fields(cls.Config)
        _require(not undocumented, f"config fields without a description: {undocumented}")
        try:
            cls.Config(iterationz=3)
        except Exception as e:  # noqa: BLE001 - any validation error naming the field will do
            _require("iterationz" in str(e), f"the error for an unknown field does not name it: {e}")
        else:
            raise ConformanceError("the config accepts unknown fields (iterationz=3)")

    # ------------------------------------------------------------------ mapping
    def test_smoke_mapping(self) -> None:
        frames = self.frames()
        backbone = self.make_backbone()
        added = backbone.add_frame(frames[0])
        _require(added > 0 and backbone.num_gaussians == added, f"add_frame added {added}")
        stats = backbone.optimize(self.iterations)
        _require(
            stats["iterations"] == self.iterations, f"{stats['iterations']} of {self.iterations} steps ran"
        )
        _require(math.isfinite(stats["loss"]), f"loss {stats['loss']}")
        for name in ("loss/color", "loss/depth", "loss/semantic"):
            _require(name in stats and math.isfinite(stats[name]), f"{name} missing or not finite in {stats}")
        _require(len(backbone.points()) == backbone.num_gaussians, "points() and num_gaussians disagree")
        memory = backbone.memory_bytes()
        _require(memory["gaussians"] > 0 and memory["keyframes"] > 0, f"memory_bytes() {memory}")

    def test_every_trainable_tensor_receives_a_gradient(self) -> None:
        check_trainable_parameters_receive_gradients(self.make_backbone(), self.frames()[0])

    def test_render_shapes_and_ranges(self) -> None:
        frames = self.frames()
        backbone = self.mapped(self.make_backbone(), frames[:1])
        for width, height in ((self.width, self.height), (self.width // 2 + 3, self.height // 2 + 1)):
            intr = frames[0].intrinsics.scaled(width, height)
            out = backbone.render(intr, frames[0].T_world_cam)
            shapes = {
                "rgb": (out.rgb, (height, width, 3)),
                "depth": (out.depth, (height, width)),
                "alpha": (out.alpha, (height, width)),
                "semantics": (out.semantics, (height, width, NUM_CLASSES)),
            }
            for key, (image, shape) in shapes.items():
                _require(
                    image.shape == shape and image.dtype == np.float32, f"{key}: {image.shape} {image.dtype}"
                )
                _require(np.all(np.isfinite(image)), f"{key} has non-finite pixels")
            _require(out.rgb.min() >= 0.0 and out.rgb.max() <= 1.0, "rgb outside [0, 1]")
            _require(out.alpha.min() >= 0.0 and out.alpha.max() <= 1.0, "alpha outside [0, 1]")
            _require(
                np.allclose(out.semantics.sum(-1), 1.0, atol=1e-4),
                "rendered class probabilities do not sum to 1",
            )
            _require(out.depth.min() >= 0.0 and out.alpha.max() > 0.5, "negative depth or nothing rendered")
            _require(np.all(out.depth[out.alpha > 0.5] > 0.0), "covered pixels without depth")

    def test_rendered_depth_matches_observation(self) -> None:
        frames = self.frames()
        backbone = self.mapped(self.make_backbone(), frames[:1])
        out = backbone.render(frames[0].intrinsics, frames[0].T_world_cam)
        gt = frames[0].depth
        ok = (out.alpha > 0.9) & frames[0].valid_depth_mask(backbone.config.max_range)
        _require(ok.mean() > 0.05, f"only {ok.mean():.3f} of the pixels are covered")
        error = float(np.median(np.abs(out.depth[ok] - gt[ok])))
        _require(error < 0.02, f"median rendered depth error {error:.4f} m (depth_convention wrong?)")

    def test_semantic_contract(self) -> None:
        check_semantic_contract(self.make_backbone(), self.frames()[0])

    def test_semantic_probs_and_points_by_label(self) -> None:
        backbone = self.mapped(self.make_backbone(), self.frames()[:1])
        probs = backbone.semantic_probs()
        _require(tuple(probs.shape) == (backbone.num_gaussians, NUM_CLASSES), f"shape {tuple(probs.shape)}")
        _require(
            torch.allclose(probs.sum(1), torch.ones_like(probs[:, 0]), atol=1e-5), "rows do not sum to 1"
        )
        per_label = [len(backbone.points(int(c))) for c in SemanticClass]
        uncertain = int((torch.as_tensor(backbone.class_labels()) == UNCERTAIN_CLASS).sum())
        _require(sum(per_label) + uncertain == backbone.num_gaussians, "points(label) misses Gaussians")

    def test_frame_without_valid_depth_adds_nothing(self) -> None:
        frames = self.frames()
        backbone = self.make_backbone()
        empty = dataclasses.replace(frames[0], depth=np.full_like(frames[0].depth, np.nan))
        _require(backbone.add_frame(empty) == 0, "a frame without depth added Gaussians")
        _require(backbone.num_gaussians == 0 and backbone.stats.frames_without_depth == 1, "not counted")
        _require(backbone.optimize(3)["iterations"] == 0, "mapping ran without keyframes")
        far = dataclasses.replace(frames[0], depth=np.full_like(frames[0].depth, 50.0))
        _require(backbone.add_frame(far) == 0, "depth beyond max_range added Gaussians")

    def test_bad_pixels_never_put_nan_into_the_map(self) -> None:
        frame = self.frames()[0]
        depth = frame.depth.copy()
        depth[::3, ::2] = np.nan
        depth[1::4, 1::3] = np.inf
        depth[2::5] = -1.0
        bad = dataclasses.replace(frame, depth=depth)
        backbone = self.make_backbone(debug=True)
        backbone.add_frame(bad)
        backbone.optimize(self.iterations)
        _require(backbone.store.nonfinite_fields() == [], f"non-finite {backbone.store.nonfinite_fields()}")
        out = backbone.render(frame.intrinsics, frame.T_world_cam)
        _require(
            all(np.all(np.isfinite(x)) for x in (out.rgb, out.depth, out.alpha, out.semantics)), "NaN render"
        )

    def test_non_finite_loss_skips_the_step(self) -> None:
        backbone = self.make_backbone(pruning=NO_PRUNING)
        backbone.add_frame(self.frames()[0])
        before = _trainable_snapshot(backbone)
        original = backbone.render_view

        def poisoned(camera):
            view = original(camera)
            view.rgb = view.rgb * float("nan")
            return view

        backbone.render_view = poisoned  # type: ignore[method-assign]
        stats = backbone.optimize(2)
        _require(stats["skipped"] == 2 and stats["iterations"] == 0, f"NaN steps were not skipped: {stats}")
        after = _trainable_snapshot(backbone)
        for name in before:
            same = all(torch.equal(x, y) for x, y in zip(before[name], after[name], strict=True))
            _require(same, f"{name!r} changed in a skipped step")

    # ------------------------------------------------------------------ state, export
    def test_state_round_trip_continues_identically(self) -> None:
        check_state_round_trip(lambda seed: self.make_backbone(seed=seed), self.frames(), self.iterations)

    def test_state_is_plain_data(self) -> None:
        state = self.mapped(self.make_backbone(), self.frames()[:1]).state_dict()

        def check(node: Any, path: str) -> None:
            if isinstance(node, dict):
                for k, v in node.items():
                    _require(isinstance(k, str), f"{path}: key {k!r} is not a string")
                    check(v, f"{path}.{k}")
            elif isinstance(node, (list, tuple)):
                for i, v in enumerate(node):
                    check(v, f"{path}[{i}]")
            elif isinstance(node, torch.Tensor):
                _require(node.device.type == "cpu", f"{path}: a {node.device} tensor")
            else:
                _require(
                    node is None or isinstance(node, (bool, int, float, str, np.ndarray)),
                    f"{path}: {type(node)}",
                )

        check(state, "state")

    def test_ply_round_trip(self) -> None:
        backbone = self.mapped(self.make_backbone(), self.frames()[:1])
        with tempfile.TemporaryDirectory() as tmp:
            path = backbone.export_ply(Path(tmp) / "map.ply")
            ply = read_gaussian_ply(path)
        n = backbone.num_gaussians
        _require(len(ply.means) == n, f"{len(ply.means)} Gaussians in the .ply, {n} in the map")
        _require(np.allclose(ply.means, backbone.points(), atol=1e-6), "the .ply centres are not points()")
        _require(ply.log_scales.shape == (n, 3), f"log_scales {ply.log_scales.shape}")
        _require(
            np.all(np.isfinite(ply.quats)) and np.all(np.linalg.norm(ply.quats, axis=1) > 0), "bad quats"
        )
        _require(np.all((ply.opacities > 0) & (ply.opacities < 1)), "opacities outside (0, 1)")
        _require(ply.f_rest.shape == (n, 45), f"f_rest {ply.f_rest.shape}")

    # ------------------------------------------------------------------ mixins
    def test_mixins_compose_from_names(self) -> None:
        backbone = self.make_backbone(mixins=["robust_mapping", "background_pruning"])
        _require(backbone.mixin_names == ["robust_mapping", "background_pruning"], f"{backbone.mixin_names}")
        backbone.add_frame(self.frames()[0])
        semantics = backbone.store[backbone.semantic_key].detach()
        neutral = backbone.neutral_semantics(len(semantics)).to(semantics)
        _require(torch.equal(semantics, neutral), "robust mapping must start new Gaussians neutral")
        stats = backbone.optimize(self.iterations)
        _require(math.isfinite(stats["loss"]), f"loss {stats['loss']}")

    def test_semantics_move_with_the_mixins(self) -> None:
        backbone = self.make_backbone(mixins=["robust_mapping", "background_pruning"], pruning=NO_PRUNING)
        check_semantics_move(backbone, self.frames()[0], self.semantic_iterations, self.min_semantic_change)

    def test_pruning_removes_only_what_the_rules_select(self) -> None:
        backbone = self.make_backbone(mixins=["background_pruning"], pruning=NO_PRUNING)
        self.mapped(backbone, self.frames()[:1])
        check_pruning_removes_only_selected(backbone)
        _require(check_pruning_removes_only_selected(backbone) == 0, "a second pruning step removed rows")

    def test_background_pruning_removes_what_is_near_the_background(self) -> None:
        backbone = self.mapped(self.make_backbone(mixins=["background_pruning"]), self.frames()[:1])
        threshold = backbone.mixins[0].config.threshold
        background = int(SemanticClass.BACKGROUND)
        expected = (backbone.semantic_distance(background) < threshold) | backbone.standard_prune_mask()
        _require(backbone.prune() == int(expected.sum()), "prune() removed another number of rows")
        _require(backbone.num_gaussians == len(expected) - int(expected.sum()), "wrong number of rows left")
        _require(not bool((backbone.semantic_distance(background) < threshold).any()), "background rows left")

    def test_remove_gaussians_keeps_fields_aligned(self) -> None:
        backbone = self.mapped(self.make_backbone(), self.frames()[:1])
        n = backbone.num_gaussians
        mask = torch.zeros(n, dtype=torch.bool, device=backbone.store.device)
        mask[::2] = True
        keep_means = backbone.store["means"].detach()[~mask].clone()
        _require(backbone.remove_gaussians(mask) == int(mask.sum()), "remove_gaussians() count")
        _require(all(backbone.store[k].shape[0] == n - int(mask.sum()) for k in backbone.store), "misaligned")
        _require(torch.equal(backbone.store["means"].detach(), keep_means), "the wrong rows were removed")
        _require(math.isfinite(backbone.optimize(2)["loss"]), "mapping after removal is not finite")


def conformance_checks(kit: BackboneConformance) -> dict[str, Callable[[], None]]:
    """Every ``test_*`` check of ``kit`` by name, in definition order."""
    names = [n for cls in reversed(type(kit).__mro__) for n in vars(cls) if n.startswith("test_")]
    return {n: getattr(kit, n) for n in dict.fromkeys(names)}


def run_conformance(kit: BackboneConformance, echo: Callable[[str], None] | None = None) -> dict[str, str]:
    """Run every check of ``kit``; returns {check name: failure message} for those that fail."""
    failures: dict[str, str] = {}
    for name, check in conformance_checks(kit).items():
        try:
            check()
        except Exception as e:  # noqa: BLE001 - every failure is reported, none stops the kit
            failures[name] = f"{type(e).__name__}: {e}"
            if echo is not None:
                echo(f"FAIL {name}: {failures[name]}")
                if not isinstance(e, ConformanceError):
                    echo(traceback.format_exc())
        else:
            if echo is not None:
                echo(f"ok   {name}")
    return failures


def main(argv: list[str] | None = None) -> int:
    """``python -m octosplat.splat.conformance NAME [NAME ...]``: check registered backbones."""
    names = sys.argv[1:] if argv is None else argv
    if not names:
        print("usage: python -m octosplat.splat.conformance BACKBONE [BACKBONE ...]", file=sys.stderr)
        return 2
    failed = 0
    for name in names:
        kit = type(f"Conformance_{name}", (BackboneConformance,), {"backbone_name": name})()
        print(f"backbone {name!r}:")
        failures = run_conformance(kit, echo=lambda line: print(f"  {line}"))
        failed += len(failures)
        print(f"  {len(conformance_checks(kit)) - len(failures)} passed, {len(failures)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
