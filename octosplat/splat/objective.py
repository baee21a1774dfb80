"""The mapping objective as named, weighted loss terms that mixins can mask, reweight or replace.

Defines what one mapping step compares: the differentiable render of a keyframe
(:class:`RenderedView`), the keyframe's targets (:class:`MappingTargets`) and the terms
(:class:`LossTerm`). It holds no backbone logic; backbones build the terms, mixins edit them.

Depth convention. ``RenderedView.depth`` is the depth the backbone *supervises*, in one of two
conventions the backbone declares (``GaussianBackbone.depth_convention``):

* ``"accumulated"``: ``sum_i w_i z_i`` over the Gaussians blended at a pixel (gsplat's ``"D"``;
  SplaTAM, SGS-SLAM and GS3LAM). It is biased low where the silhouette ``alpha = sum_i w_i``
  is below 1, which is what pulls the silhouette up at observed pixels.
* ``"expected"``: ``sum_i w_i z_i / sum_i w_i`` (gsplat's ``"ED"``; 2DGS's default).

Both the depth loss term and the densification depth test compare ``RenderedView.depth`` with
the measured depth as it is, so they always agree with each other; only :func:`expected_depth`
(what the pipeline renders and evaluates) converts to the expected depth.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal, get_args

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.splat import losses

LossFn = Callable[[Tensor, "Tensor | None", "Tensor | None", "Tensor | None"], Tensor]
"""A custom term: ``fn(pred, target, mask, pixel_weight) -> scalar`` (``target`` is None for a
regulariser of the render alone, ``target_key=None``)."""

DepthConvention = Literal["accumulated", "expected"]
"""What ``RenderedView.depth`` holds: ``sum w z`` ("accumulated") or ``sum w z / sum w`` ("expected")."""
DEPTH_CONVENTIONS: tuple[str, ...] = get_args(DepthConvention)

RENDER_MIN_ALPHA = 1e-3
"""Below this silhouette a rendered pixel has no depth (:func:`expected_depth` is 0 there)."""


@dataclass
class RenderedView:
    """A differentiable render of one camera at the mapping resolution.

    Attributes:
        rgb: [H, W, 3] colour (black background, not clamped).
        depth: [H, W] the depth the backbone supervises, metres, in the backbone's
            :data:`DepthConvention` (SGS: accumulated ``sum w z``); the depth loss and the
            densification depth test both read it as it is.
        alpha: [H, W] silhouette ``sum w``.
        semantics: [H, W, S] rendered semantic channels in the backbone's own encoding.
        extras: backbone-specific renders (normals, logits, ...), by name.
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor
    semantics: Tensor
    extras: dict[str, Tensor] = field(default_factory=dict)

    def get(self, key: str) -> Tensor:
        """The render named ``key`` (an attribute or an entry of ``extras``)."""
        if key in ("rgb", "depth", "alpha", "semantics"):
            return getattr(self, key)
        try:
            return self.extras[key]
        except KeyError:
            raise KeyError(f"the render has no {key!r}; extras: {sorted(self.extras)}") from None


def expected_depth(view: RenderedView, convention: DepthConvention) -> Tensor:
    """[H, W] expected z-depth of ``view`` in metres, 0 where the silhouette is at most
    :data:`RENDER_MIN_ALPHA` (nothing rendered).

    Args:
        view: the render.
        convention: what ``view.depth`` holds (see the module docstring).

    Raises:
        ValidationError: for an unknown convention.
    """
    alpha = view.alpha
    if convention == "accumulated":
        return torch.where(alpha > RENDER_MIN_ALPHA, view.depth / alpha.clamp(min=RENDER_MIN_ALPHA), 0.0)
    if convention == "expected":
        return torch.where(alpha > RENDER_MIN_ALPHA, view.depth, 0.0)
    raise ValidationError("depth_convention", convention, f"one of {list(DEPTH_CONVENTIONS)}")


@dataclass
class MappingTargets:
    """What a keyframe supervises, on the mapping device, at the mapping resolution.

    The backbone caches these between steps: hooks read them and never modify them in place.

    Attributes:
        rgb: [H, W, 3] float32 colour in [0, 1].
        depth: [H, W] float32 metres; 0 where there is no measurement within ``max_range``.
        valid_depth: [H, W] bool, depth > 0.
        labels: [H, W] int64 class ids, -1 where the frame had no segmentation.
        confidence: [H, W] float32 segmentation confidence in [0, 1] (0 where unlabelled).
        labelled: [H, W] bool, labels >= 0.
        semantics: [H, W, S] the labels in the backbone's semantic encoding (set by the backbone).
        extras: backbone-specific targets, by name.
    """

    rgb: Tensor
    depth: Tensor
    valid_depth: Tensor
    labels: Tensor
    confidence: Tensor
    labelled: Tensor
    semantics: Tensor | None = None
    extras: dict[str, Tensor] = field(default_factory=dict)

    def get(self, key: str) -> Tensor:
        """The target named ``key`` (an attribute or an entry of ``extras``)."""
        value = getattr(self, key, None) if key != "extras" else None
        if value is None:
            value = self.extras.get(key)
        if value is None:
            raise KeyError(f"the keyframe has no target {key!r}")
        return value


@dataclass
class LossTerm:
    """One weighted term of the mapping loss, compared between a render and a target.

    By default the term is ``alpha * L1 + (1 - alpha) * (1 - SSIM)`` between
    ``view.get(render_key)`` and ``targets.get(target_key)`` (``alpha = 1``: pure L1); a
    backbone with another form (cross-entropy, a regulariser) passes ``fn`` and sets ``alpha``
    to None; a regulariser of the render alone (no target) also sets ``target_key`` to None.
    Mixins change ``weight``, ``mask``, ``pixel_weight`` and, where it is not None, ``alpha``.

    Attributes:
        weight: factor of the term in the total loss (0 disables it; it is then not computed).
        render_key: which render the term reads.
        target_key: which target the term reads (None: none, for a custom ``fn`` only).
        alpha: L1 fraction of an L1/D-SSIM term, or None for a custom ``fn``.
        mask: [H, W] bool pixels the term averages over (None: all pixels).
        pixel_weight: [H, W] per-pixel factor, not normalised (None: 1).
        fn: custom loss ``fn(pred, target, mask, pixel_weight) -> scalar``.
    """

    weight: float
    render_key: str
    target_key: str | None
    alpha: float | None = 1.0
    mask: Tensor | None = None
    pixel_weight: Tensor | None = None
    fn: LossFn | None = None

    def __post_init__(self) -> None:
        if (self.fn is None) == (self.alpha is None):
            raise ValidationError("LossTerm.alpha", self.alpha, "a float for L1/D-SSIM terms, None with fn")
        if self.target_key is None and self.fn is None:
            raise ValidationError("LossTerm.target_key", None, "a target name for L1/D-SSIM terms")

    def restrict(self, mask: Tensor) -> None:
        """Intersect the term's pixel mask with ``mask`` [H, W] bool."""
        self.mask = mask if self.mask is None else self.mask & mask

    def evaluate(self, view: RenderedView, targets: MappingTargets) -> Tensor:
        """The term's unweighted value (a scalar tensor)."""
        pred = view.get(self.render_key)
        target = None if self.target_key is None else targets.get(self.target_key)
        if self.fn is not None:
            return self.fn(pred, target, self.mask, self.pixel_weight)
        return losses.photometric(pred, target, float(self.alpha), self.mask, self.pixel_weight)


def total_loss(
    terms: Mapping[str, LossTerm], view: RenderedView, targets: MappingTargets
) -> tuple[Tensor, dict[str, Tensor]]:
    """Weighted sum of the terms with a non-zero weight, and each term's unweighted value.

    Returns:
        (total loss tensor, {term name: detached scalar tensor}).
    """
    total: Tensor | None = None
    values: dict[str, Tensor] = {}
    for name, term in terms.items():
        if term.weight == 0.0:
            continue
        value = term.evaluate(view, targets)
        values[name] = value.detach()
        total = term.weight * value if total is None else total + term.weight * value
    if total is None:
        total = view.rgb.sum() * 0.0
    return total, values
