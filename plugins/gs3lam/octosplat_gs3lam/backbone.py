"""GS3LAM-style semantic Gaussian Splatting with known poses (mapping only, no tracking).

Isotropic 3D Gaussians that carry an RGB colour and a learned semantic feature vector; colour
and features are alpha-blended in one rasterizer pass (3 + F channels plus depth and
silhouette) and a small classifier, trained jointly with the Gaussians, decodes the rendered
feature image into class logits per pixel. Everything shared with other backbones
(keyframes, loop, mixins, checkpoints) lives in :mod:`octosplat.splat.backbone`.

Model (GS3LAM, Li et al. 2024, with known poses):

* one Gaussian per new pixel with valid depth below ``max_range``: centre back-projected from
  the pixel, radius ``depth / mean(fx, fy)`` (one-pixel footprint), opacity 0.5, colour from
  the pixel and a random feature ``(U[0, 1) - 0.5) / C0`` per channel (``C0`` the SH DC
  constant 0.2820948, as GS3LAM) or zero features (``feature_init: zero``; the robust-mapping
  mixin sets neutral features, which are zero, either way);
* fields ``means`` [N, 3], ``colors`` [N, 3], ``features`` [N, F] (free floats, blended as
  they are, no background), ``logit_opacities`` [N], ``log_scales`` [N, 1]; no rotation (a
  sphere has none); buffers ``birth_frame`` and ``source_label`` as the sgs backbone;
* the decoder is GS3LAM's 1x1 convolution from F features to C classes, i.e. a per-pixel
  ``nn.Linear(F, C)`` (Glorot-uniform initialised from the run's seed), optimised by its own
  Adam (:meth:`GS3LAMBackbone.extra_parameters`).
  **It has no bias** (GS3LAM's convolution has one): a zero feature then always decodes to
  zero logits, uniform probabilities, so ``neutral_semantics`` stays neutral however far the
  decoder has learnt, and an empty pixel (nothing rendered: zero feature) is uncertain;
* semantics: ``semantic_probs()`` = ``softmax(decoder(features))`` per Gaussian, the rendered
  probabilities ``softmax(decoder(rendered features))`` per pixel; the semantic loss is the
  per-pixel cross-entropy of the decoded logits against the labels, divided by ``log C``
  (GS3LAM's normalisation to about [0, 1]), over labelled pixels, weight 0.01;
* scale regularisation (GS3LAM's statistical bounds): with ``m`` and ``s`` the mean and
  standard deviation of the radii of all Gaussians (constants of the step), the term
  ``scale_big`` is the mean radius of the Gaussians above ``m + 2 s`` (weight 0.01) and
  ``scale_small`` the mean ``-log(radius)`` of those below ``m - 2 s`` (weight 0.001);
* frame choice (GS3LAM's random-sampling keyframe mapping, ``frame_choice: rskm``): mapping
  iteration ``i`` of a viewpoint optimises the newest keyframe when ``i % rskm_interval == 0``,
  else a keyframe drawn uniformly from all keyframes so far (the newest included);
  ``frame_choice: window`` uses the base's overlap window instead;
* depth is supervised as rendered, ``sum w z`` (GS3LAM's unnormalised depth): the
  ``"accumulated"`` convention;
* standard pruning removes Gaussians with opacity < 0.005, radius > 0.1 x scene radius and,
  as GS3LAM, radius < ``min_scale_ratio`` x scene radius.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig
from octosplat.core.types import NUM_CLASSES
from octosplat.splat.backbone import BackboneConfig, GaussianBackbone, LossWeights, standard_prune_rule
from octosplat.splat.contract import ExtraParameters, LossTerm, MappingTargets, RenderedView
from octosplat.splat.keyframes import Camera, Keyframe
from octosplat.splat.rasterizer import rasterize
from octosplat.splat.store import FieldSpec

__all__ = [
    "SH_C0",
    "GS3LAMBackbone",
    "GS3LAMConfig",
    "GS3LAMLearningRates",
    "GS3LAMLossWeights",
    "cross_entropy_term",
    "rskm_order",
    "scale_bound_terms",
]

SH_C0 = 0.28209479177387814
"""Degree-0 spherical-harmonic constant; GS3LAM draws features as ``(U[0, 1) - 0.5) / SH_C0``."""


# ----------------------------------------------------------------------------- config


class GS3LAMLearningRates(PluginConfig):
    """Adam learning rates of the GS3LAM fields and decoder (GS3LAM mapping defaults)."""

    means: float = Field(1e-4, ge=0.0, description="Centres.")
    colors: float = Field(2.5e-3, ge=0.0, description="RGB colours.")
    features: float = Field(2.5e-3, ge=0.0, description="Semantic feature vectors (GS3LAM 'obj_dc').")
    opacities: float = Field(0.05, ge=0.0, description="Opacity logits.")
    scales: float = Field(1e-3, ge=0.0, description="Log radii.")
    decoder: float = Field(5e-4, ge=0.0, description="The feature-to-class decoder (1x1 convolution).")


class GS3LAMLossWeights(LossWeights):
    """GS3LAM mapping loss weights: the vanilla colour and depth terms, cross-entropy semantics
    and the scale bounds. ``semantic_alpha`` is unused (the semantic term is a cross-entropy)."""

    semantic: float = Field(
        0.01, ge=0.0, description="Weight of the cross-entropy / log(C) semantic term (GS3LAM 'obj')."
    )
    scale_big: float = Field(
        0.01,
        ge=0.0,
        description="Weight of the mean radius above mean + 2 std of all radii (GS3LAM big_gaussian_reg).",
    )
    scale_small: float = Field(
        0.001,
        ge=0.0,
        description="Weight of the mean -log(radius) below mean - 2 std (GS3LAM small_gaussian_reg).",
    )


class GS3LAMConfig(BackboneConfig):
    """GS3LAM-style isotropic Gaussians with learned semantic features and a jointly trained
    feature-to-class decoder, with known poses."""

    type: Literal["gs3lam"] = "gs3lam"
    feature_dim: int = Field(16, ge=1, le=256, description="F: semantic feature channels per Gaussian.")
    feature_init: Literal["random", "zero"] = Field(
        "random",
        description="Features of new Gaussians: GS3LAM's (U[0,1) - 0.5) / C0 per channel, or zero "
        "(neutral: uniform class probabilities).",
    )
    frame_choice: Literal["rskm", "window"] = Field(
        "rskm",
        description="Keyframe per mapping iteration: GS3LAM's random sampling (the newest keyframe "
        "every rskm_interval-th iteration, else one drawn from all keyframes; keyframe_window unused) "
        "or the base's overlap window.",
    )
    rskm_interval: int = Field(
        5, ge=1, description="With rskm, every this-many-th iteration optimises the newest keyframe."
    )
    min_scale_ratio: float = Field(
        0.001,
        ge=0.0,
        description="Pruning also removes Gaussians smaller than this fraction of the scene radius "
        "(GS3LAM; 0 disables).",
    )
    loss: GS3LAMLossWeights = Field(default_factory=GS3LAMLossWeights, description="Loss weights.")
    lr: GS3LAMLearningRates = Field(
        default_factory=GS3LAMLearningRates, description="Learning rates per field and of the decoder."
    )


# ----------------------------------------------------------------------------- loss pieces


def _masked_mean(per_pixel: Tensor, mask: Tensor | None, pixel_weight: Tensor | None) -> Tensor:
    """Mean of [H, W] ``per_pixel`` over ``mask`` (all pixels if None), each pixel times
    ``pixel_weight`` (not normalised), as the image losses weigh; 0 for an empty mask."""
    if pixel_weight is not None:
        per_pixel = per_pixel * pixel_weight
    if mask is None:
        return per_pixel.mean()
    return torch.where(mask, per_pixel, per_pixel.new_zeros(())).sum() / mask.sum().clamp(min=1)


def cross_entropy_term(decoder: torch.nn.Module):
    """A :class:`~octosplat.splat.objective.LossTerm` function: per-pixel cross-entropy of
    ``decoder(features)`` against one-hot labels, divided by ``log C``.

    The returned ``fn(features, onehot, mask, pixel_weight)`` takes rendered features
    [H, W, F] and one-hot targets [H, W, C] (all zero where unlabelled) and returns the mean
    over ``mask`` of ``-sum_c onehot_c log softmax(decoder(f))_c / log C``, each pixel times
    ``pixel_weight``.
    """

    def fn(
        features: Tensor, onehot: Tensor | None, mask: Tensor | None, pixel_weight: Tensor | None
    ) -> Tensor:
        if onehot is None:
            raise ValidationError("LossTerm.target_key", None, "the one-hot labels ('semantics')")
        log_probs = torch.log_softmax(decoder(features), dim=-1)
        per_pixel = -(onehot * log_probs).sum(-1) / math.log(onehot.shape[-1])
        return _masked_mean(per_pixel, mask, pixel_weight)

    return fn


def scale_bound_terms(log_scales: Tensor) -> tuple[Tensor, Tensor]:
    """GS3LAM's scale bounds over all Gaussians' radii ``r = exp(log_scales)``.

    With ``m`` and ``s`` the mean and standard deviation of ``r`` (detached: constants of the
    step), returns (mean ``r`` of the radii above ``m + 2 s``, mean ``-log r`` of those below
    ``m - 2 s``); each is 0 (connected to the graph) when no radius is out of bounds.

    Args:
        log_scales: [N, 1] log radii, metres.
    """
    radii = torch.exp(log_scales).reshape(-1)
    zero = radii.sum() * 0.0
    if radii.numel() < 2:
        return zero, zero
    m, s = radii.detach().mean(), radii.detach().std()
    big = radii > m + 2.0 * s
    small = radii < m - 2.0 * s
    big_term = radii[big].mean() if bool(big.any()) else zero
    small_term = (-log_scales.reshape(-1)[small]).mean() if bool(small.any()) else zero
    return big_term, small_term


def rskm_order(
    start: int, count: int, num_keyframes: int, interval: int, rng: np.random.Generator
) -> list[int]:
    """GS3LAM's random-sampling keyframe mapping: the keyframe of each of ``count`` mapping
    iterations of a viewpoint, from its iteration ``start`` on.

    Iteration ``i`` uses the newest keyframe (index ``num_keyframes - 1``) when
    ``i % interval == 0``, else a keyframe drawn uniformly from ``0 .. num_keyframes - 1``.
    """
    newest = num_keyframes - 1
    order = []
    for i in range(start, start + count):
        if i % interval == 0 or num_keyframes == 1:
            order.append(newest)
        else:
            order.append(int(rng.integers(num_keyframes)))
    return order


# ----------------------------------------------------------------------------- the backbone


class GS3LAMBackbone(GaussianBackbone):
    """Isotropic Gaussians with learned semantic features decoded per pixel by a jointly
    trained classifier (GS3LAM without tracking); compose with ``robust_mapping`` and
    ``background_pruning`` for the paper's method."""

    name = "gs3lam"
    Config = GS3LAMConfig
    config: GS3LAMConfig
    semantic_key = "features"
    depth_convention = "accumulated"

    def __init__(self, config: GS3LAMConfig, context=None) -> None:
        super().__init__(config, context)
        f = config.feature_dim
        self.decoder = torch.nn.Linear(f, NUM_CLASSES, bias=False).to(self.device)
        generator = torch.Generator().manual_seed(
            int(self.context.seed if config.seed is None else config.seed)
        )
        # Glorot-uniform from the run's seed. torch's default for GS3LAM's 1x1 convolution
        # (bound 1/sqrt(F)) is 2.2x smaller for F = 16, C = 3, and with it GS3LAM's feature
        # learning rate moves the class probabilities about half as fast.
        bound = math.sqrt(6.0 / (f + NUM_CLASSES))
        with torch.no_grad():
            weight = torch.rand(self.decoder.weight.shape, generator=generator) * 2.0 * bound - bound
            self.decoder.weight.copy_(weight.to(self.device))

    # ------------------------------------------------------------------ fields and init
    def fields(self) -> dict[str, FieldSpec]:
        lr = self.config.lr
        return {
            "means": FieldSpec((3,), lr=lr.means),
            "colors": FieldSpec((3,), lr=lr.colors),
            "features": FieldSpec((self.config.feature_dim,), lr=lr.features),
            "logit_opacities": FieldSpec((), lr=lr.opacities),
            "log_scales": FieldSpec((1,), lr=lr.scales),
            "birth_frame": FieldSpec((), torch.int64),
            "source_label": FieldSpec((), torch.int64),
        }

    def extra_parameters(self) -> ExtraParameters:
        """The decoder, with its own learning rate (``lr.decoder``)."""
        return {"decoder": (self.decoder, self.config.lr.decoder)}

    def initial_rows(self, keyframe: Keyframe, pixels: Tensor) -> dict[str, Tensor]:
        v, u = pixels[:, 0], pixels[:, 1]
        k = keyframe.camera.intrinsics
        depth = keyframe.depth[v, u]
        n = len(pixels)
        f = self.config.feature_dim
        if self.config.feature_init == "random":
            # Drawn from the backbone's saved generator, so a resumed map adds the same rows.
            features = torch.from_numpy((self._rng.random((n, f)) - 0.5) / SH_C0).float()
        else:
            features = torch.zeros(n, f)
        return {
            "means": keyframe.world_points(pixels).float(),
            "colors": keyframe.rgb[v, u].float() / 255.0,
            "features": features,
            "logit_opacities": torch.zeros(n),
            "log_scales": torch.log(depth / (0.5 * (k.fx + k.fy)))[:, None],
            "birth_frame": torch.full((n,), keyframe.frame_id, dtype=torch.int64),
            "source_label": keyframe.labels[v, u],
        }

    # ------------------------------------------------------------------ render and losses
    def render_view(self, camera: Camera) -> RenderedView:
        """Colour, features [H, W, F], accumulated depth and silhouette in one pass."""
        s = self.store
        k = camera.intrinsics
        out = rasterize(
            s["means"],
            torch.exp(s["log_scales"]),
            None,
            torch.sigmoid(s["logit_opacities"]),
            torch.cat([s["colors"], s["features"]], dim=1),
            camera.viewmat(self.device),
            camera.K(self.device),
            k.width,
            k.height,
            backend=self.config.raster_backend,
        )
        return RenderedView(
            rgb=out.features[..., :3], depth=out.depth, alpha=out.alpha, semantics=out.features[..., 3:]
        )

    def loss_terms(self, targets: MappingTargets) -> dict[str, LossTerm]:
        """Colour and depth as the base; ``semantic`` the cross-entropy / log C of the decoded
        rendered features over labelled pixels; ``scale_big`` and ``scale_small`` the scale bounds."""
        w = self.config.loss
        terms = super().loss_terms(targets)
        terms["semantic"] = LossTerm(
            w.semantic,
            "semantics",
            "semantics",
            alpha=None,
            mask=targets.labelled,
            fn=cross_entropy_term(self.decoder),
        )
        bounds: dict[str, Tensor] = {}

        def bound(which: int):
            def fn(pred: Tensor, target: Tensor | None, mask: Tensor | None, weight: Tensor | None) -> Tensor:
                if "terms" not in bounds:
                    big, small = scale_bound_terms(self.store["log_scales"])
                    bounds["terms"] = torch.stack([big, small])
                return bounds["terms"][which]

            return fn

        terms["scale_big"] = LossTerm(w.scale_big, "alpha", None, alpha=None, fn=bound(0))
        terms["scale_small"] = LossTerm(w.scale_small, "alpha", None, alpha=None, fn=bound(1))
        return terms

    def optimize(self, iterations: int | None = None) -> dict[str, float]:
        """As the base; with ``frame_choice: rskm`` the iterations' keyframes follow
        :func:`rskm_order` (drawn from the backbone's saved generator)."""
        if self.config.frame_choice == "rskm" and self.keyframes:
            n = self.config.iterations if iterations is None else int(iterations)
            missing = n - len(self._order)
            if missing > 0:
                start = self._view_iteration + len(self._order)
                self._order.extend(
                    rskm_order(start, missing, len(self.keyframes), self.config.rskm_interval, self._rng)
                )
        return super().optimize(iterations)

    # ------------------------------------------------------------------ semantics
    def semantic_target(self, targets: MappingTargets) -> Tensor:
        """[H, W, C] one-hot labels (all zero where unlabelled)."""
        labels = targets.labels
        onehot = torch.zeros(*labels.shape, NUM_CLASSES, device=labels.device)
        labelled = labels >= 0
        onehot[labelled] = torch.nn.functional.one_hot(labels[labelled], NUM_CLASSES).float()
        return onehot

    def decode(self, features: Tensor) -> Tensor:
        """[..., C] class probabilities ``softmax(decoder(features))`` of [..., F] features."""
        return torch.softmax(self.decoder(features), dim=-1)

    def semantic_probs(self) -> Tensor:
        with torch.no_grad():
            return self.decode(self.store["features"].detach())

    def rendered_semantic_probs(self, semantics: Tensor) -> Tensor:
        with torch.no_grad():
            return self.decode(semantics)

    def neutral_semantics(self, n: int) -> Tensor:
        """[n, F] zero features: the bias-free decoder maps them to uniform probabilities."""
        return torch.zeros(n, self.config.feature_dim, device=self.device)

    # ------------------------------------------------------------------ pruning and export
    def standard_prune_mask(self) -> Tensor:
        mask = standard_prune_rule(self.store, self.config.pruning, self.scene_radius)
        if self.scene_radius is not None:
            radius = torch.exp(self.store["log_scales"].detach()).amax(dim=1)
            mask |= radius < self.config.min_scale_ratio * self.scene_radius
        return mask

    def ply_fields(self) -> dict[str, np.ndarray]:
        """The sgs layout (centres, log radii, opacity logits, RGB) plus the features as
        ``feature_0..F-1`` and the decoded class probabilities as ``semantic_0..C-1``."""
        s = self.store
        return {
            "means": s["means"].detach().cpu().numpy(),
            "log_scales": s["log_scales"].detach().cpu().numpy(),
            "logit_opacities": s["logit_opacities"].detach().cpu().numpy(),
            "colors": s["colors"].detach().clamp(0.0, 1.0).cpu().numpy(),
            "extras": {
                "feature": s["features"].detach().cpu().numpy(),
                "semantic": self.semantic_probs().cpu().numpy(),
            },
        }
