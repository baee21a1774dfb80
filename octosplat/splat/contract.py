"""The contract between a splatting backbone and its mixins: what a mixin may read and edit.

Both sides import this module and neither imports the other: the backbone base
(:mod:`octosplat.splat.backbone`) builds mixins from configs through the plugin registry, the
mixins (:mod:`octosplat.splat.mixins`, or a third party's) are written against
:class:`MixinHost` alone. A mixin may

* edit the named loss terms of every mapping step (:class:`LossTerm`: ``"color"``, ``"depth"``,
  ``"semantic"``; weights, masks, pixel weights and L1 fractions) given the keyframe's
  :class:`MappingTargets`;
* edit or drop new Gaussians before they are added (:class:`NewGaussians`);
* add rows to remove at every pruning step (a [N] bool mask, OR-ed with the backbone's own);
* read the semantics through :class:`MixinHost`: ``semantic_probs()``, ``semantic_distance(label)``,
  ``class_labels()``, ``semantic_key``, ``neutral_semantics(n)``, and reach the
  :class:`~octosplat.splat.store.GaussianStore` (``store``) to change how a field is optimised.

The semantic contract, in numbers (checked by :mod:`octosplat.splat.conformance`):

* ``semantic_probs()`` is [N, C] float (C = :data:`~octosplat.core.types.NUM_CLASSES`), every
  entry in [0, 1], every row summing to 1 (within 1e-5);
* the class rule: a Gaussian's class is its likeliest class when that probability exceeds
  ``config.class_rule.min_probability`` (default 0.5), else -1 (uncertain);
* ``neutral_semantics(n)`` are field values whose probabilities are uniform, 1/C per class
  (a Gaussian that carries no class information);
* ``semantic_distance(label)`` is [N] in [0, 1]: the L2 distance of a Gaussian's class
  probabilities to the one-hot of ``label``, over sqrt(2) (:func:`probability_distance`), 0 for a
  Gaussian exactly of class ``label``. It is defined on probabilities, not on a backbone's own
  semantic encoding, so background pruning's threshold means the same on every backbone.

The depth convention of a render (``"accumulated"`` or ``"expected"``) is stated in
:mod:`octosplat.splat.objective`; a backbone declares its own as ``depth_convention``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Protocol, Union, runtime_checkable

import torch
from pydantic import Field, SerializeAsAny, TypeAdapter, ValidationInfo, WrapValidator
from torch import Tensor

from octosplat.core.errors import PluginError, ValidationError
from octosplat.core.interfaces import BuildContext, Component, PluginConfig
from octosplat.splat.objective import (
    DEPTH_CONVENTIONS,
    RENDER_MIN_ALPHA,
    DepthConvention,
    LossTerm,
    MappingTargets,
    RenderedView,
    expected_depth,
)
from octosplat.splat.store import GaussianStore

__all__ = [
    "DEPTH_CONVENTIONS",
    "RENDER_MIN_ALPHA",
    "BackboneMixin",
    "ClassProbabilities",
    "DepthConvention",
    "ExtraParameters",
    "LossTerm",
    "MappingTargets",
    "MixinConfig",
    "MixinHost",
    "NewGaussians",
    "RenderedView",
    "PROBABILITY_SUM_ATOL",
    "build_mixins",
    "check_class_probabilities",
    "check_depth_convention",
    "expected_depth",
    "extra_parameter_list",
    "resolve_mixin_config",
    "resolve_mixin_configs",
]

log = logging.getLogger(__name__)

PROBABILITY_SUM_ATOL = 1e-5
"""How far a row of ``semantic_probs()`` may sum from 1."""

ClassProbabilities = Annotated[Tensor, "[N, C] float class probabilities; rows sum to 1"]
"""[N, C] class probabilities of N Gaussians (or [H, W, C] of a rendered image)."""

SQRT2 = 2.0**0.5

ExtraParameters = Mapping[str, tuple[Union[torch.nn.Module, Sequence[Tensor]], float]]  # noqa: UP007
"""Parameters that are not per Gaussian (a learned semantic decoder): name -> (an ``nn.Module``
or a list of leaf tensors, Adam learning rate)."""


def check_class_probabilities(probs: Tensor, rows: int, classes: int, name: str = "semantic_probs") -> None:
    """Raise unless ``probs`` is a [rows, classes] float tensor of probabilities whose rows sum to 1.

    Raises:
        ValidationError: naming ``name`` and what is wrong (shape, dtype, range or row sums).
    """
    if not isinstance(probs, Tensor) or not probs.is_floating_point():
        raise ValidationError(name, type(probs).__name__, "a float torch tensor")
    if tuple(probs.shape) != (rows, classes):
        raise ValidationError(name, f"shape {tuple(probs.shape)}", f"[{rows}, {classes}]")
    if probs.numel() == 0:
        return
    if not bool(torch.isfinite(probs).all()) or float(probs.min()) < 0.0 or float(probs.max()) > 1.0:
        raise ValidationError(name, f"values in [{float(probs.min())}, {float(probs.max())}]", "[0, 1]")
    worst = float((probs.double().sum(-1) - 1.0).abs().max())
    if worst > PROBABILITY_SUM_ATOL:
        raise ValidationError(name, f"rows summing {worst:.3g} away from 1", "rows that sum to 1")


def probability_distance(probs: Tensor, label: int) -> Tensor:
    """[N] L2 distance of class probabilities ``probs`` [N, C] to the one-hot of ``label``, over
    sqrt(2) (the largest such distance), so it lies in [0, 1].

    Raises:
        ValidationError: ``label`` is not a class id.
    """
    if not 0 <= int(label) < probs.shape[-1]:
        raise ValidationError("label", label, f"a class id in [0, {probs.shape[-1] - 1}]")
    onehot = torch.zeros_like(probs)
    onehot[..., int(label)] = 1.0
    return ((probs - onehot).norm(dim=-1) / SQRT2).clamp(0.0, 1.0)


def extra_parameter_list(name: str, source: Any) -> list[Tensor]:
    """The leaf tensors of one :data:`ExtraParameters` entry (an ``nn.Module`` or a tensor list).

    Raises:
        ValidationError: naming the entry when it is neither, or holds a tensor that is not a
            floating leaf tensor requiring gradients.
    """
    if isinstance(source, torch.nn.Module):
        params = list(source.parameters())
    elif isinstance(source, Sequence) and all(isinstance(t, Tensor) for t in source):
        params = list(source)
    else:
        raise ValidationError(
            f"extra_parameters.{name}", type(source).__name__, "an nn.Module or a tensor list"
        )
    for i, p in enumerate(params):
        if not (p.is_leaf and p.requires_grad and p.is_floating_point()):
            raise ValidationError(
                f"extra_parameters.{name}[{i}]",
                f"{p.dtype} leaf={p.is_leaf} requires_grad={p.requires_grad}",
                "a floating leaf tensor that requires grad",
            )
    return params


# ----------------------------------------------------------------------------- what a mixin edits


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


@runtime_checkable
class MixinHost(Protocol):
    """What a mixin may read and call on the backbone it is composed with (nothing else).

    Attributes:
        name: the backbone's registry name (for error messages).
        semantic_key: the store field holding the per-Gaussian semantics.
        store: the Gaussians' fields and their optimiser.
    """

    name: ClassVar[str]
    semantic_key: ClassVar[str]
    store: GaussianStore

    @property
    def num_gaussians(self) -> int:
        """N, the current number of Gaussians."""
        ...

    def semantic_probs(self) -> ClassProbabilities:
        """[N, C] class probabilities of every Gaussian (rows sum to 1)."""
        ...

    def semantic_distance(self, label: int) -> Tensor:
        """[N] distance in [0, 1] of each Gaussian's semantics to class ``label`` (0 = exactly it)."""
        ...

    def neutral_semantics(self, n: int) -> Tensor:
        """[n, ...] values of the ``semantic_key`` field whose class probabilities are uniform."""
        ...

    def class_labels(self) -> Tensor:
        """[N] int64 class of every Gaussian by the class rule (-1 uncertain)."""
        ...

    def remove_gaussians(self, mask: Tensor) -> int:
        """Remove the Gaussians where ``mask`` [N] is True; returns how many."""
        ...


class BackboneMixin(Component):
    """Base of the mixins: hooks called by the backbone's mapping loop, in the order listed.

    Hooks (all optional; the defaults do nothing), in the style of gsplat's strategies:

    * :meth:`attach` once, when the backbone is built;
    * :meth:`on_new_gaussians` before new Gaussians are added from a keyframe;
    * :meth:`configure_losses` at every mapping step, after the backbone built its terms;
    * :meth:`prune_mask` at every pruning step (rows to remove, OR-ed with the backbone's).
    """

    def attach(self, backbone: MixinHost) -> None:
        """Called once with the backbone the mixin is composed with."""

    def on_new_gaussians(self, backbone: MixinHost, new: NewGaussians) -> None:
        """Edit the initial values of new Gaussians (``new.rows``) or drop some (``new.keep``)."""

    def configure_losses(
        self, backbone: MixinHost, terms: dict[str, LossTerm], targets: MappingTargets
    ) -> None:
        """Mask, reweight or replace the loss terms of one mapping step."""

    def prune_mask(self, backbone: MixinHost) -> Tensor | None:
        """[N] bool Gaussians to remove at this pruning step, or None."""
        return None

    def state_dict(self) -> dict[str, Any]:
        """The mixin's own state (empty for stateless mixins)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""


# ----------------------------------------------------------------------------- mixin configs


def _registry(registry: Any = None) -> Any:
    if registry is not None:
        return registry
    from octosplat.plugins import get_registry

    return get_registry()


def resolve_mixin_config(value: Any, registry: Any = None) -> PluginConfig:
    """One entry of a ``mixins`` list as its mixin's validated config.

    ``"robust_mapping"`` and ``{"type": "robust_mapping", "tau": 0.5}`` become a
    ``RobustMappingConfig`` (the class is looked up in ``registry``, default the installed
    plugins); a config object passes unchanged.

    Raises:
        ValueError: for an entry that is neither a name nor a mapping with a ``type``, or names
            no registered mixin.
        pydantic.ValidationError: from the mixin's config (located at the wrong field).
    """
    if isinstance(value, PluginConfig):
        return value
    data = {"type": value} if isinstance(value, str) else value
    if not isinstance(data, dict) or not isinstance(data.get("type"), str):
        raise ValueError(f"a mixin must be a name or a mapping with a 'type', got {value!r}")
    try:
        cls = _registry(registry).get("mixin", data["type"])
    except PluginError as e:
        raise ValueError(str(e)) from None
    return cls.Config.model_validate(data)


def _validate_mixin(value: Any, handler: Any, info: ValidationInfo) -> PluginConfig:
    registry = info.context.get("registry") if isinstance(info.context, dict) else None
    return resolve_mixin_config(value, registry)


class _MixinSchema:
    """JSON schema of a mixin entry: the union, on ``type``, of the installed mixins' configs."""

    @classmethod
    def __get_pydantic_json_schema__(cls, schema: Any, handler: Any) -> Any:
        members = tuple(_registry().configs("mixin"))
        if not members:
            return handler(TypeAdapter(dict).core_schema)
        union = Annotated[Union[members], Field(discriminator="type")]  # noqa: UP007
        return handler(TypeAdapter(union).core_schema)

    @staticmethod
    def concrete_model(value: Any, registry: Any = None) -> type[PluginConfig] | None:
        """The config class an entry resolves to (for error hints), or None."""
        data = {"type": value} if isinstance(value, str) else value
        if not isinstance(data, dict) or not isinstance(data.get("type"), str):
            return None
        try:
            return _registry(registry).get("mixin", data["type"]).Config
        except PluginError:
            return None


MixinConfig = Annotated[SerializeAsAny[PluginConfig], WrapValidator(_validate_mixin), _MixinSchema]
"""The type of one ``mixins`` entry: a name or a mapping with a ``type``, validated into that
mixin's config (the only place mixin configs are resolved). Pass ``context={"registry": r}``
to ``model_validate`` to resolve against another registry than the installed plugins."""


def resolve_mixin_configs(value: Any, context: BuildContext | None = None) -> Any:
    """:func:`resolve_mixin_config` over a list; anything else is returned unchanged."""
    if not isinstance(value, Sequence) or isinstance(value, str):
        return value
    registry = context.registry if context is not None else None
    return [resolve_mixin_config(item, registry) for item in value]


def build_mixins(configs: Sequence[Any], context: BuildContext | None = None) -> list[BackboneMixin]:
    """Instantiate the mixins of ``configs`` (in order) from the plugin registry.

    Raises:
        PluginError: when a registered mixin class is not a :class:`BackboneMixin`.
    """
    registry = _registry(context.registry if context is not None else None)
    mixins = []
    for config in resolve_mixin_configs(list(configs), context):
        cls = registry.get("mixin", config.type)
        if not issubclass(cls, BackboneMixin):
            raise PluginError(f"mixin {config.type!r} ({cls.__qualname__}) is not a BackboneMixin")
        mixins.append(cls(config, context))
    return mixins


def check_depth_convention(owner: str, convention: Any) -> None:
    """Raise ValidationError unless ``convention`` is one of :data:`DEPTH_CONVENTIONS`."""
    if convention not in DEPTH_CONVENTIONS:
        raise ValidationError(f"{owner}.depth_convention", convention, f"one of {list(DEPTH_CONVENTIONS)}")
