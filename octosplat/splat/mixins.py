"""The paper's contribution as backbone mixins: robust mapping and background pruning.

Written once against the :class:`~octosplat.splat.backbone.GaussianBackbone` contract and
composed from config (``backbone: {type: sgs, mixins: [robust_mapping, background_pruning]}``);
no mixins is the vanilla backbone. A mixin never reaches into a backbone's internals: it edits
named loss terms, new Gaussians and pruning masks through the hooks of :class:`BackboneMixin`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field
from torch import Tensor

from octosplat.core.errors import PluginError
from octosplat.core.interfaces import BuildContext, Component, PluginConfig
from octosplat.core.types import NUM_CLASSES, SemanticClass
from octosplat.splat.objective import LossTerm, MappingTargets

if TYPE_CHECKING:
    from octosplat.splat.backbone import GaussianBackbone, NewGaussians

log = logging.getLogger(__name__)


class BackboneMixin(Component):
    """Base of the mixins: hooks called by the backbone's mapping loop, in the order listed.

    Hooks (all optional; the defaults do nothing), in the style of gsplat's strategies:

    * :meth:`attach` once, when the backbone is built;
    * :meth:`on_new_gaussians` before new Gaussians are added from a keyframe;
    * :meth:`configure_losses` at every mapping step, after the backbone built its terms;
    * :meth:`prune_mask` at every pruning step (rows to remove, OR-ed with the backbone's).
    """

    def attach(self, backbone: GaussianBackbone) -> None:
        """Called once with the backbone the mixin is composed with."""

    def on_new_gaussians(self, backbone: GaussianBackbone, new: NewGaussians) -> None:
        """Edit the initial values of new Gaussians (``new.rows``) or drop some (``new.keep``)."""

    def configure_losses(
        self, backbone: GaussianBackbone, terms: dict[str, LossTerm], targets: MappingTargets
    ) -> None:
        """Mask, reweight or replace the loss terms of one mapping step."""

    def prune_mask(self, backbone: GaussianBackbone) -> Tensor | None:
        """[N] bool Gaussians to remove at this pruning step, or None."""
        return None

    def state_dict(self) -> dict[str, Any]:
        """The mixin's own state (empty for stateless mixins)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""


def _term(backbone: GaussianBackbone, terms: dict[str, LossTerm], name: str) -> LossTerm:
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
        False,
        description="Semantic steps grow with the confidence-weighted evidence a Gaussian receives "
        "(Adam would normalise the confidence weighting away; see GaussianStore.set_evidence_steps).",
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

    def attach(self, backbone: GaussianBackbone) -> None:
        if self.config.evidence_steps:
            backbone.store.set_evidence_steps(backbone.semantic_key)

    def on_new_gaussians(self, backbone: GaussianBackbone, new: NewGaussians) -> None:
        if self.config.neutral_init:
            new.rows[backbone.semantic_key] = backbone.neutral_semantics(len(new))

    def configure_losses(
        self, backbone: GaussianBackbone, terms: dict[str, LossTerm], targets: MappingTargets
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
        0.2, ge=0.0, le=1.0, description="Remove Gaussians closer than this (normalised L2) to the label."
    )
    label: int = Field(
        int(SemanticClass.BACKGROUND),
        ge=0,
        lt=NUM_CLASSES,
        description="The class whose Gaussians are removed.",
    )


class BackgroundPruning(BackboneMixin):
    """At every pruning step, remove the Gaussians whose semantic distance to the background
    label (in [0, 1], see ``GaussianBackbone.semantic_distance``) is below the threshold."""

    name = "background_pruning"
    Config = BackgroundPruningConfig

    def prune_mask(self, backbone: GaussianBackbone) -> Tensor | None:
        return backbone.semantic_distance(self.config.label) < self.config.threshold


# ----------------------------------------------------------------------------- building


def _registry(context: BuildContext | None = None) -> Any:
    if context is not None and context.registry is not None:
        return context.registry
    from octosplat.plugins import get_registry

    return get_registry()


def resolve_mixin_configs(value: Any, context: BuildContext | None = None) -> Any:
    """Turn names and dicts in a ``mixins`` list into the mixins' validated configs.

    ``"robust_mapping"`` and ``{"type": "robust_mapping", "tau": 0.5}`` become
    ``RobustMappingConfig`` objects (looked up in the plugin registry); config objects pass.
    Anything that is not a list is returned unchanged for pydantic to reject.
    """
    if not isinstance(value, Sequence) or isinstance(value, str):
        return value
    out = []
    for item in value:
        if isinstance(item, PluginConfig):
            out.append(item)
            continue
        data = {"type": item} if isinstance(item, str) else item
        if not isinstance(data, dict) or not isinstance(data.get("type"), str):
            raise ValueError(f"a mixin must be a name or a mapping with a 'type', got {item!r}")
        try:
            cls = _registry(context).get("mixin", data["type"])
        except PluginError as e:
            raise ValueError(str(e)) from None
        out.append(cls.Config.model_validate(data))
    return out


def build_mixins(configs: Sequence[PluginConfig], context: BuildContext | None = None) -> list[BackboneMixin]:
    """Instantiate the mixins of ``configs`` (in order) from the plugin registry."""
    registry = _registry(context)
    mixins = []
    for config in resolve_mixin_configs(list(configs), context):
        cls = registry.get("mixin", config.type)
        if not issubclass(cls, BackboneMixin):
            raise PluginError(f"mixin {config.type!r} ({cls.__qualname__}) is not a BackboneMixin")
        mixins.append(cls(config, context))
    return mixins
