"""2DGS-style semantic surfel splatting with known poses (Huang et al. 2024; mapping only).

Oriented 2D Gaussian disks (surfels) with an RGB colour and the SGS 3-channel semantic colour
(:data:`~octosplat.splat.semantics.DEFAULT_ENCODING`), rendered in one pass of
:func:`~octosplat_surfel2d.rasterizer.rasterize_surfels` (D = 6 features plus depth,
silhouette, normals and depth distortion). Everything shared with other backbones (keyframes,
loop, mixins, checkpoints) lives in :mod:`octosplat.splat.backbone`; the semantics follow the
SGS backbone exactly, so ``robust_mapping`` and ``background_pruning`` apply unchanged.

Model:

* fields ``means`` [N, 3] (world, metres), ``quats`` [N, 4] (wxyz, unnormalised; rotation
  columns t_u, t_v and the disk normal), ``log_scales`` [N, 2] (log tangent standard deviations,
  metres), ``logit_opacities`` [N], ``colors`` [N, 3] and ``semantics`` [N, 3] (free floats,
  rendered as they are); buffers ``birth_frame`` (source frame id) and ``source_label`` (source
  pixel class), as SGS;
* one surfel per new pixel (the base's rule: valid depth where the silhouette is low or the
  map renders behind the measurement), centred on the back-projected pixel, its disk facing the
  normal of the depth image there (:mod:`octosplat_surfel2d.initialization`), tangent scales
  from the pixel's footprint ``depth / mean(fx, fy)`` (stretched along the tilt), opacity 0.5,
  colour and semantic colour from the pixel (neutral with robust mapping). Opacity 0.5, not
  2DGS's 0.1: 2DGS starts from sparse SfM points that densification multiplies, here every
  pixel gets exactly one surfel on the measured surface, and a single layer at 0.1 would render
  a silhouette far below the densification threshold (0.5), so every later keyframe would add
  a second layer where the map already explains the view;
* depth is supervised as rendered, ``sum w z`` (not normalised): the ``"accumulated"`` depth
  convention of SGS, used alike by the depth loss and the densification test, and converted to
  the expected depth (2DGS's ``depth / alpha``) by :meth:`rendered_depth`;
* loss: the base's colour, depth and semantic terms plus 2DGS's regularisers as named terms
  the mixins leave alone: ``"normal"``, normal consistency between the rendered normals and the
  normals of the rendered expected depth (2DGS weight 0.05), and ``"distortion"``, the depth
  distortion ``sum w_i w_j (z_i - z_j)^2`` on metric depth (m^2). The distortion defaults to 0,
  as 2DGS off DTU: measured depth already pins every surfel to the surface (the job the
  distortion term does for 2DGS's RGB-only input), and at the leaf and fruit silhouettes of a
  close plant view, two layers along a pixel's ray are real, not floaters;
* standard pruning removes surfels with opacity < 0.005 or a larger tangent scale above
  0.1 x the scene radius;
* the .ply holds the two log tangent scales (a flat third axis for 3DGS viewers) and the rotation.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field
from torch import Tensor
from torch.nn import functional as F

from octosplat.core.interfaces import PluginConfig
from octosplat.splat.backbone import BackboneConfig, GaussianBackbone, LossWeights, standard_prune_rule
from octosplat.splat.contract import LossTerm, MappingTargets, RenderedView
from octosplat.splat.keyframes import Camera, Keyframe
from octosplat.splat.rasterizer.reference import quat_to_rotmat
from octosplat.splat.semantics import ColorSemantics
from octosplat.splat.store import FieldSpec
from octosplat_surfel2d.initialization import depth_normals, rotmat_to_quat, surfel_frames
from octosplat_surfel2d.losses import normal_consistency_map
from octosplat_surfel2d.rasterizer import rasterize_surfels
from octosplat_surfel2d.rasterizer.constants import DEFAULT_NEAR

__all__ = ["SurfelBackbone", "SurfelConfig", "SurfelLearningRates", "SurfelLossWeights", "map_mean"]

INIT_LOGIT_OPACITY = 0.0
"""Opacity logit of a new surfel (opacity 0.5, as SGS; see the module docstring)."""


class SurfelLearningRates(PluginConfig):
    """Adam learning rates of the surfel fields (SGS-SLAM's, 2DGS's for the rotation)."""

    means: float = Field(1e-4, ge=0.0, description="Centres (SGS-SLAM; 2DGS 1.6e-4 x scene extent).")
    quats: float = Field(1e-3, ge=0.0, description="Rotation quaternions (2DGS).")
    scales: float = Field(1e-3, ge=0.0, description="Log tangent scales (SGS-SLAM; 2DGS 5e-3).")
    opacities: float = Field(0.05, ge=0.0, description="Opacity logits (SGS-SLAM and 2DGS).")
    colors: float = Field(2.5e-3, ge=0.0, description="RGB colours (SGS-SLAM; 2DGS's SH DC rate).")
    semantics: float = Field(2.5e-3, ge=0.0, description="Semantic colours (SGS-SLAM).")


class SurfelLossWeights(LossWeights):
    """The vanilla loss weights plus 2DGS's geometry regularisers (mixins leave those alone)."""

    normal: float = Field(
        0.05,
        ge=0.0,
        description="Weight of the normal consistency term (2DGS lambda_normal), over pixels with depth.",
    )
    distortion: float = Field(
        0.0,
        ge=0.0,
        description="Weight of the depth distortion term on metric depth, m^2 (2DGS lambda_dist: 0, "
        "DTU 1000 on NDC depth); 0 because measured depth already holds the surfels on the surface.",
    )


class SurfelConfig(BackboneConfig):
    """2DGS-style semantic surfel splatting with known poses."""

    type: Literal["surfel2d"] = "surfel2d"
    lr: SurfelLearningRates = Field(
        default_factory=SurfelLearningRates, description="Learning rates per field."
    )
    loss: SurfelLossWeights = Field(
        default_factory=SurfelLossWeights, description="Loss weights, with the 2DGS regularisers."
    )
    near_plane: float = Field(
        DEFAULT_NEAR,
        gt=0.0,
        description="Surfel centres and ray hits nearer than this are not rendered, metres "
        "(2DGS hard-codes 0.2, which hides most of a close manipulator view).",
    )
    raster_backend: Literal["auto", "cpu", "gsplat", "reference"] = Field(
        "auto",
        description="Surfel rasterizer backend (auto: gsplat's rasterization_2dgs on a CUDA device "
        "when gsplat is installed, the compiled CPU kernel on the CPU, else the pure-PyTorch reference).",
    )


def map_mean(
    values: Tensor, target: Tensor | None, mask: Tensor | None, pixel_weight: Tensor | None
) -> Tensor:
    """A regulariser term: mean of a rendered [H, W] map over ``mask`` (all pixels if None),
    each pixel times ``pixel_weight`` (not normalised), as the image losses weigh; 0 for an
    empty mask (connected to the graph). ``target`` is unused (the term has none)."""
    if pixel_weight is not None:
        values = values * pixel_weight
    if mask is None:
        return values.mean()
    return torch.where(mask, values, values.new_zeros(())).sum() / mask.sum().clamp(min=1)


class SurfelBackbone(ColorSemantics, GaussianBackbone):
    """Semantic 2D Gaussian surfels mapped from posed RGB-D-semantic frames (2DGS without its
    SfM initialisation, with SGS-SLAM's per-pixel growth and losses); compose with
    ``robust_mapping`` and ``background_pruning`` for the paper's method."""

    name = "surfel2d"
    Config = SurfelConfig
    config: SurfelConfig
    semantic_key = "semantics"
    depth_convention = "accumulated"

    def fields(self) -> dict[str, FieldSpec]:
        lr = self.config.lr
        return {
            "means": FieldSpec((3,), lr=lr.means),
            "quats": FieldSpec((4,), lr=lr.quats),
            "log_scales": FieldSpec((2,), lr=lr.scales),
            "logit_opacities": FieldSpec((), lr=lr.opacities),
            "colors": FieldSpec((3,), lr=lr.colors),
            "semantics": FieldSpec((3,), lr=lr.semantics),
            "birth_frame": FieldSpec((), torch.int64),
            "source_label": FieldSpec((), torch.int64),
        }

    def initial_rows(self, keyframe: Keyframe, pixels: Tensor) -> dict[str, Tensor]:
        v, u = pixels[:, 0].cpu(), pixels[:, 1].cpu()
        k = keyframe.camera.intrinsics
        K = torch.as_tensor(k.K, dtype=torch.float64)
        depth = keyframe.depth.double()
        normals, _ = depth_normals(depth, K)
        rays = torch.stack(
            [(u.double() + 0.5 - k.cx) / k.fx, (v.double() + 0.5 - k.cy) / k.fy, torch.ones(len(u))], dim=1
        )
        frames, stretch = surfel_frames(normals[v, u], F.normalize(rays, dim=1))
        R_wc = torch.as_tensor(keyframe.camera.T_world_cam[:3, :3], dtype=torch.float64)
        footprint = depth[v, u] / (0.5 * (k.fx + k.fy))
        labels = keyframe.labels[v, u]
        n = len(pixels)
        return {
            "means": keyframe.world_points(pixels).float(),
            "quats": rotmat_to_quat(R_wc @ frames).float(),
            "log_scales": torch.log(torch.stack([footprint * stretch, footprint], dim=1)).float(),
            "logit_opacities": torch.full((n,), INIT_LOGIT_OPACITY),
            "colors": keyframe.rgb[v, u].float() / 255.0,
            "semantics": self.encoding.encode(labels),
            "birth_frame": torch.full((n,), keyframe.frame_id, dtype=torch.int64),
            "source_label": labels,
        }

    def render_view(self, camera: Camera) -> RenderedView:
        """Colour, accumulated depth, silhouette and semantics, with ``extras``: ``"normals"``
        [H, W, 3] (``sum w n``, camera frame), ``"distortion"`` [H, W] (m^2, 0 when its weight
        is 0 on the reference backend) and ``"normal_error"`` [H, W] (the 2DGS normal
        consistency map against the normals of the expected depth ``depth / alpha``)."""
        s = self.store
        k = camera.intrinsics
        K = camera.K(self.device)
        out = rasterize_surfels(
            s["means"],
            s["quats"],
            torch.exp(s["log_scales"]),
            torch.sigmoid(s["logit_opacities"]),
            torch.cat([s["colors"], s["semantics"]], dim=1),
            camera.viewmat(self.device),
            K,
            k.width,
            k.height,
            near=self.config.near_plane,
            backend=self.config.raster_backend,
            distortion=self.config.loss.distortion > 0.0,
        )
        normal_error = normal_consistency_map(out.normals, out.expected_depth(), out.alpha, K)
        return RenderedView(
            rgb=out.features[..., :3],
            depth=out.depth,
            alpha=out.alpha,
            semantics=out.features[..., 3:],
            extras={"normals": out.normals, "distortion": out.distortion, "normal_error": normal_error},
        )

    def loss_terms(self, targets: MappingTargets) -> dict[str, LossTerm]:
        """The base's terms plus ``"normal"`` (over interior pixels with depth; the image border
        has no depth normal) and ``"distortion"`` (over pixels with depth)."""
        terms = super().loss_terms(targets)
        w = self.config.loss
        interior = torch.zeros_like(targets.valid_depth)
        interior[1:-1, 1:-1] = True
        terms["normal"] = LossTerm(
            w.normal, "normal_error", None, alpha=None, mask=targets.valid_depth & interior, fn=map_mean
        )
        terms["distortion"] = LossTerm(
            w.distortion, "distortion", None, alpha=None, mask=targets.valid_depth, fn=map_mean
        )
        return terms

    def surfel_normals(self) -> Tensor:
        """[N, 3] unit disk normals in the world frame (the rotation's third column; the sign is
        arbitrary: the rasterizer turns each disk towards the camera)."""
        return quat_to_rotmat(self.store["quats"].detach())[:, :, 2]

    def standard_prune_mask(self) -> Tensor:
        return standard_prune_rule(self.store, self.config.pruning, self.scene_radius)

    def ply_fields(self) -> dict[str, np.ndarray]:
        s = self.store
        return {
            "means": s["means"].detach().cpu().numpy(),
            "log_scales": s["log_scales"].detach().cpu().numpy(),
            "logit_opacities": s["logit_opacities"].detach().cpu().numpy(),
            "colors": s["colors"].detach().clamp(0.0, 1.0).cpu().numpy(),
            "quats": s["quats"].detach().cpu().numpy(),
            "extras": {"semantic": s["semantics"].detach().cpu().numpy()},
        }
