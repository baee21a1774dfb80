"""The paper's contribution as backbone mixins: robust mapping and background pruning.

Written once against the backbone contract (:mod:`octosplat.splat.contract`, which is all they
import of the splatting side) and composed from config
(``backbone: {type: sgs, mixins: [robust_mapping, background_pruning]}``); no mixins is the
vanilla backbone. A mixin never reaches into a backbone's internals: it edits named loss terms,
new Gaussians and pruning masks through the hooks of :class:`BackboneMixin`, and reads the
backbone through :class:`~octosplat.splat.contract.MixinHost`.
"""

from __future__ import annotations

import logging
from typing import Literal

import torch
from pydantic import Field
from torch import Tensor

from octosplat.core.errors import PluginError
from octosplat.core.interfaces import PluginConfig
from octosplat.core.types import NUM_CLASSES, SemanticClass
from octosplat.splat.contract import BackboneMixin, LossTerm, MappingTargets, MixinHost, NewGaussians

__all__ = [
    "BackboneMixin",
    "BackgroundPruning",
    "BackgroundPruningConfig",
    "RobustMapping",
    "RobustMappingConfig",
    "foreground_mask",
]

log = logging.getLogger(__name__)


def _term(backbone: MixinHost, terms: dict[str, LossTerm], name: str) -> LossTerm:
    try:
        return terms[name]
    except KeyError:
        raise PluginError(
            f"backbone {backbone.name!r} offers no loss term {name!r} (terms: {sorted(terms)}); "
            "every backbone must name its colour, depth and semantic terms"
        ) from None


# ----------------------------------------------------------------------------- robust mapping


class RobustMappingConfig(PluginConfig):
    """Robust mapping: foreground-only geometry and colour, confidence-weighted semantics."""

    type: Literal["robust_mapping"] = "robust_mapping"
    lambda_depth: float = Field(0.5, ge=0.0, description="lambda_1: weight of the depth term.")
    lambda_color: float = Field(1.0, ge=0.0, description="lambda_2: weight of the colour term.")
    lambda_semantic: float = Field(0.1, ge=0.0, description="lambda_3: weight of the semantic term.")
    alpha: float = Field(0.8, ge=0.0, le=1.0, description="L1 fraction of the colour term (rest D-SSIM).")
    semantic_alpha: float = Field(
        1.0, ge=0.0, le=1.0, description="L1 fraction of the semantic term (the paper's L_s is pure L1)."
    )
    tau: float = Field(0.4, ge=0.0, le=1.0, description="Confidence threshold of the foreground mask.")
    confidence_exponent: float = Field(
        2.0,
        ge=0.0,
        description="Semantic pixel weight = confidence ** this (paper: 2; the authors' code used 3).",
    )
    neutral_init: bool = Field(True, description="Start new Gaussians with neutral semantics.")
    evidence_steps: bool = Field(
        True,
        description="Semantic steps grow with the confidence-weighted evidence a Gaussian receives "
        "(plain Adam normalises the confidence weighting away; false: plain Adam, as SGS-SLAM; see "
        "GaussianStore.set_evidence_steps and docs/robustness.md).",
    )


def foreground_mask(targets: MappingTargets, tau: float) -> Tensor:
    """[H, W] bool foreground F: labelled, not background, confidence > ``tau``, valid depth."""
    return (
        targets.labelled
        & (targets.labels != int(SemanticClass.BACKGROUND))
        & (targets.confidence > tau)
        & targets.valid_depth
    )


class RobustMapping(BackboneMixin):
    """The paper's mapping loss: depth and colour only over the foreground mask F, the semantic
    term over every labelled pixel weighted by ``confidence ** exponent``, and neutral semantics
    for new Gaussians (so background can be learnt, then pruned)."""

    name = "robust_mapping"
    Config = RobustMappingConfig

    def attach(self, backbone: MixinHost) -> None:
        if self.config.evidence_steps:
            backbone.store.set_evidence_steps(backbone.semantic_key)

    def on_new_gaussians(self, backbone: MixinHost, new: NewGaussians) -> None:
        if self.config.neutral_init:
            new.rows[backbone.semantic_key] = backbone.neutral_semantics(len(new))

    def configure_losses(
        self, backbone: MixinHost, terms: dict[str, LossTerm], targets: MappingTargets
    ) -> None:
        c = self.config
        fg = foreground_mask(targets, c.tau)
        for name, weight, alpha in (
            ("depth", c.lambda_depth, None),
            ("color", c.lambda_color, c.alpha),
        ):
            term = _term(backbone, terms, name)
            term.weight = weight
            term.restrict(fg)
            if alpha is not None and term.alpha is not None:
                term.alpha = alpha
        semantic = _term(backbone, terms, "semantic")
        semantic.weight = c.lambda_semantic
        weight = targets.confidence**c.confidence_exponent
        semantic.pixel_weight = weight if semantic.pixel_weight is None else semantic.pixel_weight * weight
        if semantic.alpha is not None:
            semantic.alpha = c.semantic_alpha


# ----------------------------------------------------------------------------- background pruning


class BackgroundPruningConfig(PluginConfig):
    """Background pruning: remove Gaussians whose semantics converged to the background."""

    type: Literal["background_pruning"] = "background_pruning"
    threshold: float = Field(
        0.3,
        ge=0.0,
        le=1.0,
        description="Remove Gaussians closer than this to the label (distance in [0, 1], see 'distance').",
    )
    distance: Literal["probability", "semantic_color"] = Field(
        "probability",
        description=(
            "'probability': L2 distance of the class probabilities to the label's one-hot over "
            "sqrt(2), the same on every backbone (the contract's semantic_distance); "
            "'semantic_color': the paper authors' rule, L2 distance of the semantic colour to the "
            "label's colour over sqrt(3), for backbones with colour semantics (SGS, surfel2d; "
            "their threshold 0.2)."
        ),
    )
    label: int = Field(
        int(SemanticClass.BACKGROUND),
        ge=0,
        lt=NUM_CLASSES,
        description="The class whose Gaussians are removed.",
    )
    min_age: int = Field(
        0,
        ge=0,
        description="Keyframes a Gaussian must have seen added after the one it was born from before "
        "it may be pruned (0: at any age, the authors' rule); needs the backbone's birth_frame buffer.",
    )


class BackgroundPruning(BackboneMixin):
    """At every pruning step, remove the Gaussians whose semantic distance to the background
    label (in [0, 1]) is below the threshold: by default the contract's probability distance
    (``MixinHost.semantic_distance``), so one threshold means the same on every backbone."""

    name = "background_pruning"
    Config = BackgroundPruningConfig

    def attach(self, backbone: MixinHost) -> None:
        if self.config.min_age > 0 and "birth_frame" not in backbone.store:
            raise PluginError(
                f"background_pruning.min_age: {self.config.min_age} needs a backbone whose store has a "
                f"birth_frame buffer; {getattr(backbone, 'name', type(backbone).__name__)!r} has none: use 0"
            )
        if self.config.distance == "semantic_color" and not callable(
            getattr(backbone, "color_distance", None)
        ):
            raise PluginError(
                f"background_pruning.distance: 'semantic_color' needs a backbone with colour "
                f"semantics (color_distance); {getattr(backbone, 'name', type(backbone).__name__)!r} "
                "has none: use 'probability'"
            )

    def prune_mask(self, backbone: MixinHost) -> Tensor | None:
        if self.config.distance == "semantic_color":
            d = backbone.color_distance(self.config.label)  # type: ignore[attr-defined]
        else:
            d = backbone.semantic_distance(self.config.label)
        mask = d < self.config.threshold
        if self.config.min_age > 0:
            mask &= self.ages(backbone) >= self.config.min_age
        return mask

    @staticmethod
    def ages(backbone: MixinHost) -> Tensor:
        """[N] int64 keyframes added after each Gaussian's birth keyframe (its ``birth_frame``)."""
        births = backbone.store["birth_frame"]
        ids = sorted(int(k.frame_id) for k in getattr(backbone, "keyframes", []))
        kf = torch.tensor(ids, dtype=births.dtype, device=births.device)
        return len(ids) - torch.searchsorted(kf, births.contiguous(), right=True)
