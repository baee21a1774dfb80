"""The base every splatting backbone builds on: shared config and the mapping loop.

A backbone subclasses :class:`GaussianBackbone` and supplies what differs between Gaussian
models: its per-Gaussian fields, how pixels become Gaussians, a differentiable render, its
semantic representation and, where it has them, parameters that are not per Gaussian (a learned
semantic decoder, :meth:`GaussianBackbone.extra_parameters`). The base owns everything shared:
keyframes, the mapping window, the loop, loss terms, pruning schedule, mixin hooks, NaN guards,
rendering for the pipeline, checkpoints and PLY export. It never imports a backbone plugin, nor
the mixins: what a mixin may read and edit is :mod:`octosplat.splat.contract`, which both import.

Modules a backbone uses: :mod:`~octosplat.splat.store` (per-Gaussian fields and their Adam),
:mod:`~octosplat.splat.keyframes` (keyframes, cameras, the mapping window),
:mod:`~octosplat.splat.objective` (renders, targets, loss terms, the depth convention),
:mod:`~octosplat.splat.rasterizer` (differentiable rendering, CPU or gsplat) and
:mod:`~octosplat.splat.export` (the 3DGS .ply).
"""

from __future__ import annotations

import abc
import copy
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field, model_validator
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import (
    UNCERTAIN_CLASS,
    BuildContext,
    PluginConfig,
    RenderOutput,
    SplatBackbone,
)
from octosplat.core.types import CameraIntrinsics, Frame, check_rigid
from octosplat.splat.contract import (
    RENDER_MIN_ALPHA,
    BackboneMixin,
    ClassProbabilities,
    DepthConvention,
    ExtraParameters,
    LossTerm,
    MappingTargets,
    MixinConfig,
    NewGaussians,
    RenderedView,
    build_mixins,
    check_depth_convention,
    expected_depth,
    extra_parameter_list,
    probability_distance,
)
from octosplat.splat.finite import all_finite
from octosplat.splat.keyframes import Camera, Keyframe, iteration_order, mapping_window
from octosplat.splat.objective import total_loss
from octosplat.splat.store import FieldSpec, GaussianStore

__all__ = [
    "RENDER_MIN_ALPHA",
    "STATE_VERSION",
    "BackboneConfig",
    "GaussianBackbone",
    "MappingStats",
    "NewGaussians",
]

log = logging.getLogger(__name__)

STATE_VERSION = 1

EXTRA_ADAM_EPS = 1e-15
"""Adam epsilon of the non-per-Gaussian parameters (that of the Gaussians' store)."""
EXTRA_ADAM_BETAS = (0.9, 0.999)
"""Adam betas of the non-per-Gaussian parameters (those of the Gaussians' store)."""


# ----------------------------------------------------------------------------- config


class LossWeights(PluginConfig):
    """Vanilla loss weights (SplaTAM / SGS-SLAM mapping defaults); mixins may override them."""

    color: float = Field(0.5, ge=0.0, description="Weight of the colour term (SGS-SLAM 'im').")
    color_alpha: float = Field(
        0.8, ge=0.0, le=1.0, description="L1 fraction of the colour term (rest D-SSIM)."
    )
    depth: float = Field(1.0, ge=0.0, description="Weight of the depth L1 term.")
    semantic: float = Field(0.1, ge=0.0, description="Weight of the semantic term (SGS-SLAM 'seg').")
    semantic_alpha: float = Field(
        0.8, ge=0.0, le=1.0, description="L1 fraction of the semantic term (rest D-SSIM)."
    )


class PruningConfig(PluginConfig):
    """Standard pruning (SplaTAM/SGS-SLAM): at mapping iteration ``i`` of a viewpoint, prune when
    ``start_after <= i <= stop_after`` and ``i % every == 0``; mixins prune at the same steps."""

    start_after: int = Field(0, ge=0, description="First mapping iteration (per viewpoint) that may prune.")
    every: int = Field(20, ge=1, description="Prune at iterations that are multiples of this.")
    stop_after: int = Field(20, ge=0, description="Last mapping iteration (per viewpoint) that may prune.")
    min_opacity: float = Field(0.005, ge=0.0, le=1.0, description="Remove Gaussians less opaque than this.")
    max_scale_ratio: float = Field(
        0.1, gt=0.0, description="Remove Gaussians larger than this fraction of the scene radius."
    )
    scene_radius_depth_ratio: float = Field(
        3.0, gt=0.0, description="Scene radius = max depth of the first keyframe / this."
    )


class DensifyConfig(PluginConfig):
    """Where a new keyframe adds Gaussians: pixels with valid depth that the map does not explain."""

    silhouette_threshold: float = Field(
        0.5, ge=0.0, le=1.0, description="Add where the rendered silhouette is below this."
    )
    depth_error: float = Field(
        0.03,
        gt=0.0,
        description="Add where the map renders behind the measurement by more than this, metres "
        "(the paper authors' absolute rule; SplaTAM used 50x the median error).",
    )


class ClassRule(PluginConfig):
    """How a Gaussian's class probabilities become its class: part of every backbone's contract,
    used by the fruit targets, the evaluation and the reports alike."""

    min_probability: float = Field(
        0.5,
        ge=0.0,
        lt=1.0,
        description="A Gaussian takes its likeliest class only when that class's probability exceeds "
        "this; otherwise it is uncertain (class -1): neither fruit nor background.",
    )


class BackboneConfig(PluginConfig):
    """Fields every Gaussian backbone shares (each backbone's ``Config`` subclasses this and adds
    ``type`` and its learning rates)."""

    iterations: int = Field(60, ge=0, description="K_mapping: mapping iterations per viewpoint.")
    max_range: float = Field(
        1.0, gt=0.0, description="Depth beyond this (metres) is neither mapped nor supervised."
    )
    downscale: int = Field(
        2, ge=1, le=16, description="Map at 1/downscale of the camera resolution (640x480 -> 320x240)."
    )
    keyframe_window: int = Field(
        24,
        ge=0,
        description="Keyframes optimised per viewpoint (newest, previous, random overlapping); 0 = all.",
    )
    reset_optimizer_every_frame: bool = Field(
        True, description="Restart Adam (zero moments) at every new keyframe, as SplaTAM/SGS-SLAM do."
    )
    loss: LossWeights = Field(default_factory=LossWeights, description="Vanilla loss weights.")
    pruning: PruningConfig = Field(
        default_factory=PruningConfig, description="Standard pruning schedule and rules."
    )
    densify: DensifyConfig = Field(
        default_factory=DensifyConfig, description="Rules for adding Gaussians per keyframe."
    )
    seed: int | None = Field(None, description="Seed of the keyframe draws; None uses the run's seed.")
    raster_backend: Literal["auto", "cpu", "reference", "gsplat"] = Field(
        "auto", description="Rasterizer backend (auto: gsplat on CUDA, else the compiled CPU kernel)."
    )
    class_rule: ClassRule = Field(
        default_factory=ClassRule, description="How class probabilities become a Gaussian's class."
    )
    debug: bool = Field(False, description="Check every parameter for NaN/inf after each step (slower).")
    mixins: list[MixinConfig] = Field(
        default_factory=list,
        description="Mixins applied in order, e.g. [robust_mapping, background_pruning]; empty = vanilla.",
    )

    @model_validator(mode="after")
    def _check_mixins(self) -> BackboneConfig:
        names = [getattr(m, "type", None) for m in self.mixins]
        if len(set(names)) != len(names):
            raise ValueError(f"mixins: {names} lists a mixin twice")
        return self


# ----------------------------------------------------------------------------- counters


@dataclass
class MappingStats:
    """Running counters of a backbone (reported by the pipeline)."""

    frames: int = 0
    frames_without_depth: int = 0
    iterations: int = 0
    skipped_steps: int = 0
    added: int = 0
    pruned: int = 0


def standard_prune_rule(store: GaussianStore, pruning: PruningConfig, scene_radius: float | None) -> Tensor:
    """[N] bool: SplaTAM / SGS-SLAM's standard pruning of a store with ``logit_opacities`` [N] and
    ``log_scales`` [N, K]: opacity below ``pruning.min_opacity``, or (once the scene radius is
    known) a largest scale above ``pruning.max_scale_ratio`` times the scene radius."""
    mask = torch.sigmoid(store["logit_opacities"].detach()) < pruning.min_opacity
    if scene_radius is not None:
        largest = torch.exp(store["log_scales"].detach()).amax(dim=1)
        mask |= largest > pruning.max_scale_ratio * scene_radius
    return mask


# ----------------------------------------------------------------------------- base class


class GaussianBackbone(SplatBackbone):
    """Base of the splatting backbones: the shared mapping loop over a :class:`GaussianStore`.

    Subclasses implement :meth:`fields`, :meth:`initial_rows`, :meth:`render_view`,
    :meth:`semantic_target`, :meth:`semantic_probs`, :meth:`rendered_semantic_probs`,
    :meth:`neutral_semantics`, :meth:`standard_prune_mask` and :meth:`ply_fields`; they may
    override :meth:`loss_terms`, :meth:`semantic_distance`, :meth:`extra_parameters` and
    :meth:`rendered_depth`, and declare :attr:`depth_convention`. The store must have a
    ``means`` [N, 3] field (world centres, metres) and the field named by ``semantic_key``.
    It implements :class:`~octosplat.splat.contract.MixinHost`, what the mixins may use.
    """

    Config: ClassVar[type[BackboneConfig]]
    semantic_key: ClassVar[str] = "semantics"
    """Store field that holds the per-Gaussian semantics (what a mixin initialises)."""
    depth_convention: ClassVar[DepthConvention] = "accumulated"
    """What ``RenderedView.depth`` of :meth:`render_view` holds: ``"accumulated"`` ``sum w z``
    (SplaTAM, SGS-SLAM, GS3LAM) or ``"expected"`` ``sum w z / sum w`` (2DGS). The depth loss and
    the densification depth test use it as it is; :meth:`rendered_depth` converts."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        check_depth_convention(cls.__qualname__, cls.depth_convention)

    def __init__(self, config: BackboneConfig, context: BuildContext | None = None) -> None:
        super().__init__(config, context)
        self.config: BackboneConfig = config
        self.device = torch.device(self.context.device)
        self.store = GaussianStore(self.fields(), device=self.device)
        for key in ("means", self.semantic_key):
            if key not in self.store:
                raise ValidationError(f"{self.name}.fields", sorted(self.store), f"a field named {key!r}")
        self.keyframes: list[Keyframe] = []
        self.stats = MappingStats()
        self.scene_radius: float | None = None
        seed = self.context.seed if config.seed is None else config.seed
        self._rng = np.random.default_rng(seed)
        self._window: list[int] = []
        self._order: list[int] = []
        self._targets: dict[int, MappingTargets] = {}
        self._view_iteration = 0
        self._extra: dict[str, tuple[list[Tensor], float]] | None = None
        self._extra_optimizer: torch.optim.Adam | None = None
        self._undo: dict[str, Any] | None = None
        self.mixins: list[BackboneMixin] = build_mixins(config.mixins, self.context)
        for mixin in self.mixins:
            mixin.attach(self)

    # ------------------------------------------------------------------ what a backbone supplies
    @abc.abstractmethod
    def fields(self) -> dict[str, FieldSpec]:
        """The per-Gaussian fields and their learning rates (from ``self.config``)."""

    @abc.abstractmethod
    def initial_rows(self, keyframe: Keyframe, pixels: Tensor) -> dict[str, Tensor]:
        """Initial values of one Gaussian per pixel ``pixels`` [M, 2] (v, u) of ``keyframe`` (all
        with valid depth); one [M, ...] tensor per field."""

    @abc.abstractmethod
    def render_view(self, camera: Camera) -> RenderedView:
        """Differentiable render of the current Gaussians for ``camera``."""

    @abc.abstractmethod
    def semantic_target(self, targets: MappingTargets) -> Tensor:
        """[H, W, S] the keyframe's labels in the backbone's semantic encoding."""

    @abc.abstractmethod
    def semantic_probs(self) -> ClassProbabilities:
        """[N, C] class probabilities of every Gaussian (entries in [0, 1], rows sum to 1)."""

    @abc.abstractmethod
    def rendered_semantic_probs(self, semantics: Tensor) -> ClassProbabilities:
        """[H, W, C] class probabilities of a rendered semantic image [H, W, S]."""

    @abc.abstractmethod
    def neutral_semantics(self, n: int) -> Tensor:
        """[n, ...] values of the ``semantic_key`` field that carry no class information:
        :meth:`semantic_probs` of such a Gaussian is uniform (1/C per class)."""

    @abc.abstractmethod
    def standard_prune_mask(self) -> Tensor:
        """[N] bool: Gaussians the backbone's own rules remove at a pruning step."""

    @abc.abstractmethod
    def ply_fields(self) -> dict[str, np.ndarray]:
        """Arguments of :func:`octosplat.splat.export.write_gaussian_ply` for the current map."""

    def rendered_depth(self, view: RenderedView) -> Tensor:
        """[H, W] expected z-depth in metres for :meth:`render`, 0 where the silhouette is at
        most :data:`RENDER_MIN_ALPHA` (:func:`~octosplat.splat.objective.expected_depth` of the
        view in :attr:`depth_convention`)."""
        return expected_depth(view, self.depth_convention)

    def extra_parameters(self) -> ExtraParameters:
        """Parameters that are not per Gaussian (e.g. a learned semantic decoder).

        Returns:
            name -> (an ``nn.Module`` or a list of leaf tensors, Adam learning rate). Default:
            none. They are optimised with the Gaussians: zero-grad'ed, checked for finite
            gradients and stepped by an Adam (the store's epsilon and betas) at every mapping
            step, restarted with the Gaussians' when ``reset_optimizer_every_frame``, saved by
            :meth:`state_dict` and restored in place by :meth:`load_state_dict`. Called once,
            on first use (after the subclass's ``__init__``); return the same objects always.
        """
        return {}

    def semantic_distance(self, label: int) -> Tensor:
        """[N] distance in [0, 1] of each Gaussian's class probabilities to class ``label``
        (:func:`~octosplat.splat.contract.probability_distance`: L2 to the one-hot, over sqrt(2)).

        Part of the contract, the same on every backbone (the conformance kit checks it): a
        backbone changes its semantics through :meth:`semantic_probs`, not here.
        """
        return probability_distance(self.semantic_probs(), label)

    def loss_terms(self, targets: MappingTargets) -> dict[str, LossTerm]:
        """The vanilla terms: colour over all pixels, depth over valid depth, semantics over
        labelled pixels, weighted by ``config.loss``."""
        w = self.config.loss
        return {
            "color": LossTerm(w.color, "rgb", "rgb", alpha=w.color_alpha),
            "depth": LossTerm(w.depth, "depth", "depth", alpha=1.0, mask=targets.valid_depth),
            "semantic": LossTerm(
                w.semantic, "semantics", "semantics", alpha=w.semantic_alpha, mask=targets.labelled
            ),
        }

    # ------------------------------------------------------------------ SplatBackbone
    @property
    def num_gaussians(self) -> int:
        """Current number of Gaussians."""
        return len(self.store)

    def add_frame(self, frame: Frame) -> int:
        """Keep ``frame`` as a keyframe and add Gaussians where the map does not explain it.

        A frame without valid depth within ``max_range`` is counted and ignored (no keyframe).

        Returns:
            The number of Gaussians added.
        """
        keyframe = Keyframe.from_frame(frame, self.config.downscale, self.config.max_range)
        if keyframe.num_valid_depth == 0:
            self.stats.frames_without_depth += 1
            log.warning(
                "frame %d has no valid depth within %.2f m; ignored", frame.frame_id, self.config.max_range
            )
            return 0
        if self.scene_radius is None:
            self.scene_radius = float(keyframe.depth.max()) / self.config.pruning.scene_radius_depth_ratio
        if self.config.reset_optimizer_every_frame:
            self.store.reset_optimizer()
            self._reset_extra_optimizer()
        self.keyframes.append(keyframe)
        added = self._add_gaussians(len(self.keyframes) - 1)
        self._window = mapping_window(self.keyframes, self.config.keyframe_window, self._rng)
        self._order = []
        self._targets = {}
        self._view_iteration = 0
        self.stats.frames += 1
        self.stats.added += added
        return added

    def optimize(self, iterations: int | None = None) -> dict[str, float]:
        """Run ``iterations`` (default ``config.iterations``) mapping steps over the window.

        Returns:
            ``loss`` (mean total), ``loss/<term>`` means, ``iterations``, ``skipped``, ``pruned``,
            ``num_gaussians`` and ``seconds``.
        """
        iterations = self.config.iterations if iterations is None else int(iterations)
        t0 = time.perf_counter()
        sums: dict[str, Tensor] = {}
        done = skipped = pruned = 0
        if not self.keyframes:
            iterations = 0
        for _ in range(iterations):
            if not self._order:
                self._order = iteration_order(self._window, self._rng)
            index = self._order.pop(0)
            values = self._mapping_step(index)
            if values is None:
                skipped += 1
            else:
                done += 1
                for k, v in values.items():
                    sums[k] = sums[k] + v if k in sums else v
            pruned += self._maybe_prune(self._view_iteration)
            self._view_iteration += 1
            if self.config.debug:
                self.check_finite()
        self.stats.iterations += done
        self.stats.skipped_steps += skipped
        out = {k: float(v) / done for k, v in sums.items()}
        out.update(
            iterations=float(done),
            skipped=float(skipped),
            pruned=float(pruned),
            num_gaussians=float(self.num_gaussians),
            seconds=time.perf_counter() - t0,
        )
        return out

    def render(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> RenderOutput:
        """Render colour, depth (:meth:`rendered_depth`), class probabilities and silhouette."""
        camera = Camera(intrinsics, check_rigid(T_world_cam, "T_world_cam"))
        with torch.no_grad():
            view = self.render_view(camera)
            depth = self.rendered_depth(view)
            probs = self.rendered_semantic_probs(view.semantics)
        return RenderOutput(
            rgb=view.rgb.clamp(0.0, 1.0).float().cpu().numpy(),
            depth=depth.float().cpu().numpy(),
            semantics=probs.float().cpu().numpy(),
            alpha=view.alpha.clamp(0.0, 1.0).float().cpu().numpy(),
        )

    @property
    def mixin_names(self) -> list[str]:
        """Registry names of the mixins, in the order they apply."""
        return [m.name for m in self.mixins]

    def class_labels(self) -> Tensor:
        """[N] int64 class of every Gaussian: its likeliest class where that class's probability
        exceeds ``config.class_rule.min_probability``, else :data:`UNCERTAIN_CLASS` (-1)."""
        probs = self.semantic_probs()
        p, label = probs.max(dim=1)
        return torch.where(p > self.config.class_rule.min_probability, label, UNCERTAIN_CLASS)

    def points(self, label: int | None = None) -> np.ndarray:
        """[N, 3] float64 Gaussian centres, optionally those of class ``label`` (:meth:`class_labels`)."""
        means = self.store["means"].detach()
        if label is not None:
            means = means[self.class_labels() == int(label)]
        return means.double().cpu().numpy()

    def memory_bytes(self) -> dict[str, int]:
        """Bytes of the map: Gaussian fields, Adam state and keyframes (CPU)."""
        store = self.store.nbytes()
        keyframes = sum(
            t.numel() * t.element_size()
            for k in self.keyframes
            for t in (k.rgb, k.depth, k.labels, k.confidence)
        )
        extra = sum(
            p.numel() * p.element_size() for params, _ in self._extra_groups().values() for p in params
        )
        if self._extra_optimizer is not None:
            extra += sum(
                v.numel() * v.element_size()
                for state in self._extra_optimizer.state.values()
                for v in state.values()
                if torch.is_tensor(v)
            )
        return {"gaussians": store["fields"], "adam": store["adam"], "keyframes": keyframes, "extra": extra}

    def remove_gaussians(self, mask: Tensor) -> int:
        """Remove the Gaussians where ``mask`` [N] is True; returns how many."""
        removed = self.store.remove(mask)
        self.stats.pruned += removed
        return removed

    # ------------------------------------------------------------------ the loop
    def mapping_targets(self, index: int) -> MappingTargets:
        """Keyframe ``index``'s targets on the device, semantics in the backbone's encoding
        (cached for the keyframes of the current window)."""
        targets = self._targets.get(index)
        if targets is None:
            targets = self.keyframes[index].targets(self.device)
            targets.semantics = self.semantic_target(targets)
            self._targets[index] = targets
        return targets

    def mapping_loss(self, index: int) -> tuple[Tensor, dict[str, Tensor]]:
        """The mapping loss of keyframe ``index`` as one step computes it: render, the
        backbone's terms, every mixin's :meth:`~BackboneMixin.configure_losses`, the weighted sum.

        Returns:
            (total loss, {term name: detached unweighted value}); nothing is stepped.
        """
        keyframe = self.keyframes[index]
        targets = self.mapping_targets(index)
        view = self.render_view(keyframe.camera)
        terms = self.loss_terms(targets)
        for mixin in self.mixins:
            mixin.configure_losses(self, terms, targets)
        return total_loss(terms, view, targets)

    def _mapping_step(self, index: int) -> dict[str, Tensor] | None:
        """One render + loss + backward + Adam step on keyframe ``index``; the loss values
        (detached scalars), or None when the step was skipped."""
        if self.num_gaussians == 0:
            return None
        keyframe = self.keyframes[index]
        loss, values = self.mapping_loss(index)
        if not loss.requires_grad:
            return None
        if not bool(torch.isfinite(loss)):
            shown = {k: float(v) for k, v in values.items()}
            log.warning("non-finite mapping loss %s on keyframe %d; step skipped", shown, keyframe.frame_id)
            self.zero_grad()
            return None
        loss.backward()
        if not self.gradients_finite():
            log.warning("non-finite gradients on keyframe %d; step skipped", keyframe.frame_id)
            self.zero_grad()
            return None
        self.store.step()
        if self._extra_optimizer is not None:
            self._extra_optimizer.step()
        self.zero_grad()
        values = {f"loss/{k}": v for k, v in values.items()}
        values["loss"] = loss.detach()
        return values

    # ------------------------------------------------------------------ all trainable parameters
    def trainable_parameters(self) -> dict[str, list[Tensor]]:
        """Every optimised tensor by name: the store's trainable fields (one [N, ...] tensor
        each) and the :meth:`extra_parameters` (``extra.<name>``: their tensors)."""
        out = {name: [self.store[name]] for name in self.store.parameter_names}
        out.update({f"extra.{name}": params for name, (params, _) in self._extra_groups().items()})
        return out

    def zero_grad(self) -> None:
        """Drop the gradients of the Gaussians and of the extra parameters."""
        self.store.zero_grad()
        if self._extra_optimizer is not None:
            self._extra_optimizer.zero_grad(set_to_none=True)

    def gradients_finite(self) -> bool:
        """Whether every existing gradient (Gaussians and extra parameters) is finite."""
        if not self.store.gradients_finite():
            return False
        grads = [p.grad for params, _ in self._extra_groups().values() for p in params if p.grad is not None]
        return all_finite(*grads)

    def _extra_groups(self) -> dict[str, tuple[list[Tensor], float]]:
        """The validated :meth:`extra_parameters` (collected once) and their optimiser."""
        if self._extra is None:
            groups: dict[str, tuple[list[Tensor], float]] = {}
            for name, entry in dict(self.extra_parameters()).items():
                if not (isinstance(entry, tuple) and len(entry) == 2):
                    raise ValidationError(
                        f"{self.name}.extra_parameters.{name}",
                        type(entry).__name__,
                        "a (module or tensors, lr) pair",
                    )
                source, lr = entry
                if not (isinstance(lr, (int, float)) and lr >= 0.0):
                    raise ValidationError(
                        f"{self.name}.extra_parameters.{name}.lr", lr, "a learning rate >= 0"
                    )
                params = extra_parameter_list(name, source)
                if params:
                    groups[name] = (params, float(lr))
            self._extra = groups
            self._extra_optimizer = self._new_extra_optimizer()
        return self._extra

    def _new_extra_optimizer(self, lrs: dict[str, float] | None = None) -> torch.optim.Adam | None:
        groups = self._extra or {}
        if not groups:
            return None
        fused = all(p.device.type in ("cpu", "cuda") for params, _ in groups.values() for p in params)
        return torch.optim.Adam(
            [
                {"params": params, "lr": (lrs or {}).get(name, lr), "name": name}
                for name, (params, lr) in groups.items()
            ],
            lr=0.0,
            betas=EXTRA_ADAM_BETAS,
            eps=EXTRA_ADAM_EPS,
            fused=fused,
        )

    def _extra_lrs(self) -> dict[str, float]:
        if self._extra_optimizer is None:
            return {}
        return {g["name"]: float(g["lr"]) for g in self._extra_optimizer.param_groups}

    def _reset_extra_optimizer(self) -> None:
        """Forget the extra parameters' Adam moments and step counts (learning rates kept)."""
        if self._extra_groups():
            self._extra_optimizer = self._new_extra_optimizer(self._extra_lrs())

    def check_finite(self) -> None:
        """Raise FloatingPointError naming every field (and extra parameter) that holds NaN or inf."""
        bad = self.store.nonfinite_fields()
        for name, (params, _) in self._extra_groups().items():
            if any(not bool(torch.isfinite(p).all()) for p in params):
                bad.append(f"extra.{name}")
        if bad:
            raise FloatingPointError(f"{self.name}: non-finite values in {bad} after a mapping step")

    def _maybe_prune(self, iteration: int) -> int:
        p = self.config.pruning
        if p.start_after <= iteration <= p.stop_after and iteration % p.every == 0:
            return self.prune()
        return 0

    def prune(self) -> int:
        """One pruning step now: the backbone's standard rules OR-ed with every mixin's mask.

        Returns:
            The number of Gaussians removed.
        """
        if self.num_gaussians == 0:
            return 0
        with torch.no_grad():
            mask = self.standard_prune_mask()
            for mixin in self.mixins:
                extra = mixin.prune_mask(self)
                if extra is not None:
                    mask = mask | extra
        return self.remove_gaussians(mask)

    def new_gaussian_mask(self, keyframe: Keyframe, targets: MappingTargets) -> Tensor:
        """[H, W] bool pixels of ``keyframe`` that get a new Gaussian: valid depth where the
        silhouette is low or the map renders behind the measurement by more than the threshold.

        "Renders behind" compares ``view.depth`` in the backbone's :attr:`depth_convention`
        with the measured depth, exactly as the depth loss term does."""
        mask = targets.valid_depth
        if self.num_gaussians == 0:
            return mask
        d = self.config.densify
        view = self.render_view(keyframe.camera)
        behind = (view.depth > targets.depth) & ((view.depth - targets.depth).abs() > d.depth_error)
        return mask & ((view.alpha < d.silhouette_threshold) | behind)

    def _add_gaussians(self, index: int) -> int:
        keyframe = self.keyframes[index]
        with torch.no_grad():
            targets = keyframe.targets(self.device)
            mask = self.new_gaussian_mask(keyframe, targets).cpu()
            pixels = torch.nonzero(mask)
            if len(pixels) == 0:
                return 0
            new = NewGaussians(
                rows=self.initial_rows(keyframe, pixels),
                pixels=pixels,
                labels=keyframe.labels[mask].to(self.device),
                confidence=keyframe.confidence[mask].to(self.device),
                keyframe=index,
            )
            for mixin in self.mixins:
                mixin.on_new_gaussians(self, new)
            keep = new.keep
            rows = {k: v[keep] for k, v in new.rows.items()} if not bool(keep.all()) else new.rows
            return len(self.store.add(rows))

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Gaussians, Adam state, keyframes, random state and counters (CPU tensors, plain values)."""
        return {
            "version": STATE_VERSION,
            "backbone": self.name,
            "store": self.store.state_dict(),
            "keyframes": [k.state_dict() for k in self.keyframes],
            "rng": self._rng.bit_generator.state,
            "window": list(self._window),
            "order": list(self._order),
            "view_iteration": self._view_iteration,
            "scene_radius": self.scene_radius,
            "stats": dict(vars(self.stats)),
            "mixins": {m.name: m.state_dict() for m in self.mixins},
            "extra": self._extra_state_dict(),
        }

    def _extra_state_dict(self) -> dict[str, Any]:
        groups = self._extra_groups()
        lrs = self._extra_lrs()
        out: dict[str, Any] = {}
        for name, (params, _) in groups.items():
            adam = []
            for p in params:
                state = self._extra_optimizer.state.get(p, {}) if self._extra_optimizer is not None else {}
                adam.append(
                    {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in state.items()}
                )
            out[name] = {
                "values": [p.detach().cpu().clone() for p in params],
                "lr": lrs[name],
                "adam": adam,
            }
        return out

    def _check_extra_state_dict(self, state: dict[str, Any]) -> None:
        groups = self._extra_groups()
        if set(state) != set(groups):
            raise ValidationError("state.extra", sorted(state), f"the extra parameters {sorted(groups)}")
        for name, (params, _) in groups.items():
            shapes = [tuple(torch.as_tensor(v).shape) for v in state[name]["values"]]
            if shapes != [tuple(p.shape) for p in params]:
                raise ValidationError(
                    f"state.extra.{name}", f"shapes {shapes}", f"{[tuple(p.shape) for p in params]}"
                )

    def _load_extra_state_dict(self, state: dict[str, Any]) -> None:
        groups = self._extra_groups()
        for name, (params, _) in groups.items():
            values = state[name]["values"]
            with torch.no_grad():
                for p, v in zip(params, values, strict=True):
                    p.copy_(torch.as_tensor(v).to(device=p.device, dtype=p.dtype))
        self._extra_optimizer = self._new_extra_optimizer({n: float(state[n]["lr"]) for n in groups})
        for name, (params, _) in groups.items():
            for p, saved in zip(params, state[name]["adam"], strict=True):
                if saved:
                    self._extra_optimizer.state[p] = {
                        k: torch.as_tensor(v).to(p.device).clone()
                        if isinstance(v, (Tensor, np.ndarray))
                        else v
                        for k, v in saved.items()
                    }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a map saved by :meth:`state_dict`; mapping then continues identically.

        Raises:
            ValidationError: when the state comes from another backbone or version, or its
                extra parameters do not match :meth:`extra_parameters` (nothing is changed).
        """
        if state.get("backbone") != self.name or state.get("version") != STATE_VERSION:
            raise ValidationError(
                "state",
                f"backbone {state.get('backbone')!r} v{state.get('version')}",
                f"a {self.name!r} state of version {STATE_VERSION}",
            )
        self._check_extra_state_dict(state.get("extra", {}))
        self.store.load_state_dict(state["store"])
        self.keyframes = [Keyframe.from_state_dict(k) for k in state["keyframes"]]
        self._rng.bit_generator.state = state["rng"]
        self._window = [int(i) for i in state["window"]]
        self._order = [int(i) for i in state["order"]]
        self._view_iteration = int(state["view_iteration"])
        self._targets = {}
        radius = state["scene_radius"]
        self.scene_radius = None if radius is None else float(radius)
        self.stats = MappingStats(**{k: int(v) for k, v in state["stats"].items()})
        self._load_extra_state_dict(state.get("extra", {}))
        for mixin in self.mixins:
            mixin.load_state_dict(state.get("mixins", {}).get(mixin.name, {}))

    # ------------------------------------------------------------------ undoable updates
    def begin_update(self) -> None:
        """Start an undoable update: copies of the Gaussians and their Adam state on the device,
        the keyframe list (keyframes are never edited), random state, window and counters."""
        self._undo = {
            "store": self.store.snapshot(),
            "keyframes": list(self.keyframes),
            "rng": self._rng.bit_generator.state,
            "window": list(self._window),
            "order": list(self._order),
            "view_iteration": self._view_iteration,
            "scene_radius": self.scene_radius,
            "stats": MappingStats(**vars(self.stats)),
            "extra": self._extra_state_dict(),
            "mixins": copy.deepcopy({m.name: m.state_dict() for m in self.mixins}),
        }

    def commit_update(self) -> None:
        """Keep the update; drop its copies."""
        self._undo = None

    def rollback_update(self) -> None:
        """Put the map and its optimisers back bit for bit as :meth:`begin_update` found them.

        Raises:
            RuntimeError: when no update was begun.
        """
        if self._undo is None:
            raise RuntimeError(f"{type(self).__name__}.rollback_update without begin_update")
        undo, self._undo = self._undo, None
        self.store.restore(undo["store"])
        self.keyframes = undo["keyframes"]
        self._rng.bit_generator.state = undo["rng"]
        self._window, self._order = undo["window"], undo["order"]
        self._view_iteration = undo["view_iteration"]
        self.scene_radius = undo["scene_radius"]
        self.stats = undo["stats"]
        self._targets = {}
        self._load_extra_state_dict(undo["extra"])
        for mixin in self.mixins:
            mixin.load_state_dict(undo["mixins"].get(mixin.name, {}))

    def nonfinite_fields(self) -> list[str]:
        """Names of the Gaussian fields, their Adam state (``adam.<field>``) and the extra
        parameters (``extra.<name>``) that hold NaN or inf."""
        bad = self.store.nonfinite_fields()
        for name in self.store.parameter_names:
            state = self.store.optimizer.state.get(self.store[name], {})
            if any(
                torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all())
                for v in state.values()
            ):
                bad.append(f"adam.{name}")
        for name, (params, _) in self._extra_groups().items():
            if any(not bool(torch.isfinite(p).all()) for p in params):
                bad.append(f"extra.{name}")
        return bad

    def export_ply(self, path: str | Path) -> Path:
        """Write the Gaussians as a standard 3DGS .ply of :meth:`ply_fields` (see
        :mod:`octosplat.splat.export`); returns the path written."""
        from octosplat.splat.export import write_gaussian_ply

        return write_gaussian_ply(path, **self.ply_fields())
