"""The contract every splatting backbone builds on: shared config, the mapping loop, and the small
interface the mixins (robust mapping, background pruning) are written against.

A backbone subclasses :class:`GaussianBackbone` and supplies what differs between Gaussian
models: its per-Gaussian fields, how pixels become Gaussians, a differentiable render, and its
semantic representation. The base owns everything shared: keyframes, the mapping window, the
loop, loss terms, pruning schedule, mixin hooks, NaN guards, rendering for the pipeline,
checkpoints and PLY export. It never imports a backbone plugin.

What a mixin may rely on (and nothing else):

* ``semantic_probs()`` [N, C] and ``semantic_distance(label)`` [N] per Gaussian, and
  ``class_labels()`` [N] (the class rule: likeliest class above ``class_rule.min_probability``,
  else uncertain);
* ``semantic_key`` (the store field with the semantics) and ``neutral_semantics(n)``;
* ``remove_gaussians(mask)`` and ``store`` (a :class:`~octosplat.splat.store.GaussianStore`);
* loss terms by name (``"color"``, ``"depth"``, ``"semantic"``) and their weights, masks and
  pixel weights, handed to :meth:`BackboneMixin.configure_losses` every step;
* new Gaussians before they are added (:class:`NewGaussians`), and pruning steps.
"""

from __future__ import annotations

import abc
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field, SerializeAsAny, field_validator, model_validator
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
from octosplat.splat.keyframes import Camera, Keyframe, iteration_order, mapping_window
from octosplat.splat.mixins import BackboneMixin, build_mixins, resolve_mixin_configs
from octosplat.splat.objective import LossTerm, MappingTargets, RenderedView, total_loss
from octosplat.splat.store import FieldSpec, GaussianStore

log = logging.getLogger(__name__)

RENDER_MIN_ALPHA = 1e-3
"""Below this silhouette a rendered pixel has no depth (``depth = sum w z / alpha`` above it)."""

STATE_VERSION = 1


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
    mixins: list[SerializeAsAny[PluginConfig]] = Field(
        default_factory=list,
        description="Mixins applied in order, e.g. [robust_mapping, background_pruning]; empty = vanilla.",
    )

    @field_validator("mixins", mode="before")
    @classmethod
    def _resolve_mixins(cls, value: Any) -> Any:
        return resolve_mixin_configs(value)

    @model_validator(mode="after")
    def _check_mixins(self) -> BackboneConfig:
        names = [getattr(m, "type", None) for m in self.mixins]
        if len(set(names)) != len(names):
            raise ValueError(f"mixins: {names} lists a mixin twice")
        return self


# ----------------------------------------------------------------------------- contract types


@dataclass
class NewGaussians:
    """Gaussians about to be added from the pixels of a keyframe, for mixins to edit.

    Attributes:
        rows: store field -> [M, ...] initial values (edit in place, keep the row count).
        pixels: [M, 2] int64 (v, u) source pixel of each Gaussian at the mapping resolution.
        labels: [M] int64 class id of the source pixel (-1 unlabelled).
        confidence: [M] float32 segmentation confidence of the source pixel.
        keyframe: index of the keyframe they come from.
        keep: [M] bool; rows a mixin sets to False are not added.
    """

    rows: dict[str, Tensor]
    pixels: Tensor
    labels: Tensor
    confidence: Tensor
    keyframe: int
    keep: Tensor = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.keep is None:
            self.keep = torch.ones(len(self), dtype=torch.bool, device=self.labels.device)

    def __len__(self) -> int:
        return int(self.labels.shape[0])


@dataclass
class MappingStats:
    """Running counters of a backbone (reported by the pipeline)."""

    frames: int = 0
    frames_without_depth: int = 0
    iterations: int = 0
    skipped_steps: int = 0
    added: int = 0
    pruned: int = 0


# ----------------------------------------------------------------------------- base class


class GaussianBackbone(SplatBackbone):
    """Base of the splatting backbones: the shared mapping loop over a :class:`GaussianStore`.

    Subclasses implement :meth:`fields`, :meth:`initial_rows`, :meth:`render_view`,
    :meth:`semantic_target`, :meth:`semantic_probs`, :meth:`rendered_semantic_probs`,
    :meth:`neutral_semantics`, :meth:`standard_prune_mask` and :meth:`ply_fields`; they may
    override :meth:`loss_terms`, :meth:`semantic_distance` and :meth:`rendered_depth`. The
    store must have a ``means`` [N, 3] field (world centres, metres) and the field named by
    ``semantic_key``.
    """

    Config: ClassVar[type[BackboneConfig]]
    semantic_key: ClassVar[str] = "semantics"
    """Store field that holds the per-Gaussian semantics (what a mixin initialises)."""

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
    def semantic_probs(self) -> Tensor:
        """[N, C] class probabilities of every Gaussian (rows sum to 1)."""

    @abc.abstractmethod
    def rendered_semantic_probs(self, semantics: Tensor) -> Tensor:
        """[H, W, C] class probabilities of a rendered semantic image [H, W, S]."""

    @abc.abstractmethod
    def neutral_semantics(self, n: int) -> Tensor:
        """[n, ...] semantic field values that carry no class information."""

    @abc.abstractmethod
    def standard_prune_mask(self) -> Tensor:
        """[N] bool: Gaussians the backbone's own rules remove at a pruning step."""

    @abc.abstractmethod
    def ply_fields(self) -> dict[str, np.ndarray]:
        """Arguments of :func:`octosplat.splat.export.write_gaussian_ply` for the current map."""

    def rendered_depth(self, view: RenderedView) -> Tensor:
        """[H, W] z-depth in metres for :meth:`render`, 0 where nothing is rendered.

        Default: the accumulated depth divided by the silhouette where it exceeds
        :data:`RENDER_MIN_ALPHA` (override when ``view.depth`` is already normalised).
        """
        alpha = view.alpha
        return torch.where(alpha > RENDER_MIN_ALPHA, view.depth / alpha.clamp(min=RENDER_MIN_ALPHA), 0.0)

    def semantic_distance(self, label: int) -> Tensor:
        """[N] distance in [0, 1] of each Gaussian's semantics to class ``label``.

        Default: L2 distance of the class distribution to the one-hot ``label``, over sqrt(2).
        """
        probs = self.semantic_probs()
        onehot = torch.zeros_like(probs)
        onehot[:, label] = 1.0
        return (probs - onehot).norm(dim=-1) / math.sqrt(2.0)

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
        return {"gaussians": store["fields"], "adam": store["adam"], "keyframes": keyframes}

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

    def _mapping_step(self, index: int) -> dict[str, Tensor] | None:
        """One render + loss + backward + Adam step on keyframe ``index``; the loss values
        (detached scalars), or None when the step was skipped."""
        if self.num_gaussians == 0:
            return None
        keyframe = self.keyframes[index]
        targets = self.mapping_targets(index)
        view = self.render_view(keyframe.camera)
        terms = self.loss_terms(targets)
        for mixin in self.mixins:
            mixin.configure_losses(self, terms, targets)
        loss, values = total_loss(terms, view, targets)
        if not loss.requires_grad:
            return None
        if not bool(torch.isfinite(loss)):
            shown = {k: float(v) for k, v in values.items()}
            log.warning("non-finite mapping loss %s on keyframe %d; step skipped", shown, keyframe.frame_id)
            self.store.zero_grad()
            return None
        loss.backward()
        if not self.store.gradients_finite():
            log.warning("non-finite gradients on keyframe %d; step skipped", keyframe.frame_id)
            self.store.zero_grad()
            return None
        self.store.step()
        self.store.zero_grad()
        values = {f"loss/{k}": v for k, v in values.items()}
        values["loss"] = loss.detach()
        return values

    def check_finite(self) -> None:
        """Raise FloatingPointError naming every field that holds NaN or inf."""
        bad = self.store.nonfinite_fields()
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
        silhouette is low or the map renders behind the measurement by more than the threshold."""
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
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a map saved by :meth:`state_dict`; mapping then continues identically.

        Raises:
            ValidationError: when the state comes from another backbone or version.
        """
        if state.get("backbone") != self.name or state.get("version") != STATE_VERSION:
            raise ValidationError(
                "state",
                f"backbone {state.get('backbone')!r} v{state.get('version')}",
                f"a {self.name!r} state of version {STATE_VERSION}",
            )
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
        for mixin in self.mixins:
            mixin.load_state_dict(state.get("mixins", {}).get(mixin.name, {}))

    def export_ply(self, path: str | Path) -> Path:
        """Write the Gaussians as a standard 3DGS .ply (see :mod:`octosplat.splat.export`)."""
        from octosplat.splat.export import write_gaussian_ply

        return write_gaussian_ply(path, **self.ply_fields())
