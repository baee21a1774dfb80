"""SGS-SLAM-style semantic Gaussian Splatting with known poses (mapping only, no tracking).

Isotropic 3D Gaussians with an RGB colour and a 3-channel semantic colour, rendered together in
one rasterizer pass (D = 6 features plus depth and silhouette). Everything shared with other
backbones (keyframes, loop, mixins, checkpoints) lives in :mod:`octosplat.splat.backbone`.

Model (SplaTAM / SGS-SLAM, as the paper uses it):

* one Gaussian per new pixel with valid depth below ``max_range``: centre back-projected from
  the pixel, radius ``depth / mean(fx, fy)`` at the mapping resolution (one-pixel footprint),
  opacity 0.5, colour and semantic colour from the pixel (vanilla) or neutral semantics
  (robust mapping);
* fields ``means`` [N, 3], ``colors`` [N, 3] and ``semantics`` [N, 3] (free floats, rendered
  as they are), ``logit_opacities`` [N], ``log_scales`` [N, 1]; no rotation (a sphere has
  none); buffers ``birth_frame`` (source frame id) and ``source_label`` (source pixel class);
* depth is supervised as rendered, ``sum w z`` (not normalised, as SplaTAM): the
  ``"accumulated"`` depth convention, used alike by the depth loss and the densification test;
* standard pruning removes Gaussians with opacity < 0.005 or radius > 0.1 x scene radius.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from octosplat.core.interfaces import PluginConfig
from octosplat.splat.backbone import BackboneConfig, GaussianBackbone, standard_prune_rule
from octosplat.splat.contract import RenderedView
from octosplat.splat.keyframes import Camera, Keyframe
from octosplat.splat.rasterizer import rasterize
from octosplat.splat.semantics import ColorSemantics
from octosplat.splat.store import FieldSpec


class SGSLearningRates(PluginConfig):
    """Adam learning rates of the SGS fields (SGS-SLAM mapping defaults)."""

    means: float = Field(1e-4, ge=0.0, description="Centres (paper authors' code: 1e-5).")
    colors: float = Field(2.5e-3, ge=0.0, description="RGB colours.")
    semantics: float = Field(2.5e-3, ge=0.0, description="Semantic colours (paper authors' code: 0.02).")
    opacities: float = Field(0.05, ge=0.0, description="Opacity logits (paper authors' code: 0.01).")
    scales: float = Field(1e-3, ge=0.0, description="Log radii (paper authors' code: 0.009).")


class SGSConfig(BackboneConfig):
    """SGS-SLAM-style isotropic semantic Gaussian Splatting with known poses."""

    type: Literal["sgs"] = "sgs"
    lr: SGSLearningRates = Field(default_factory=SGSLearningRates, description="Learning rates per field.")


class SGSBackbone(ColorSemantics, GaussianBackbone):
    """Isotropic semantic Gaussians mapped from posed RGB-D-semantic frames (SGS-SLAM without
    tracking); compose with ``robust_mapping`` and ``background_pruning`` for the paper's method."""

    name = "sgs"
    Config = SGSConfig
    semantic_key = "semantics"
    depth_convention = "accumulated"

    def fields(self) -> dict[str, FieldSpec]:
        lr = self.config.lr
        return {
            "means": FieldSpec((3,), lr=lr.means),
            "colors": FieldSpec((3,), lr=lr.colors),
            "semantics": FieldSpec((3,), lr=lr.semantics),
            "logit_opacities": FieldSpec((), lr=lr.opacities),
            "log_scales": FieldSpec((1,), lr=lr.scales),
            "birth_frame": FieldSpec((), torch.int64),
            "source_label": FieldSpec((), torch.int64),
        }

    def initial_rows(self, keyframe: Keyframe, pixels: Tensor) -> dict[str, Tensor]:
        v, u = pixels[:, 0], pixels[:, 1]
        k = keyframe.camera.intrinsics
        depth = keyframe.depth[v, u]
        labels = keyframe.labels[v, u]
        n = len(pixels)
        return {
            "means": keyframe.world_points(pixels).float(),
            "colors": keyframe.rgb[v, u].float() / 255.0,
            "semantics": self.encoding.encode(labels),
            "logit_opacities": torch.zeros(n),
            "log_scales": torch.log(depth / (0.5 * (k.fx + k.fy)))[:, None],
            "birth_frame": torch.full((n,), keyframe.frame_id, dtype=torch.int64),
            "source_label": labels,
        }

    def render_view(self, camera: Camera) -> RenderedView:
        s = self.store
        k = camera.intrinsics
        out = rasterize(
            s["means"],
            torch.exp(s["log_scales"]),
            None,
            torch.sigmoid(s["logit_opacities"]),
            torch.cat([s["colors"], s["semantics"]], dim=1),
            camera.viewmat(self.device),
            camera.K(self.device),
            k.width,
            k.height,
            backend=self.config.raster_backend,
        )
        return RenderedView(
            rgb=out.features[..., :3], depth=out.depth, alpha=out.alpha, semantics=out.features[..., 3:]
        )

    def standard_prune_mask(self) -> Tensor:
        return standard_prune_rule(self.store, self.config.pruning, self.scene_radius)

    def ply_fields(self) -> dict[str, np.ndarray]:
        s = self.store
        return {
            "means": s["means"].detach().cpu().numpy(),
            "log_scales": s["log_scales"].detach().cpu().numpy(),
            "logit_opacities": s["logit_opacities"].detach().cpu().numpy(),
            "colors": s["colors"].detach().clamp(0.0, 1.0).cpu().numpy(),
            "extras": {"semantic": s["semantics"].detach().cpu().numpy()},
        }
