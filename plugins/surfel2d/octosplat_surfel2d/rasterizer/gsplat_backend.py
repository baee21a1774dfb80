"""CUDA backend: renders surfels through gsplat's ``rasterization_2dgs`` (optional dependency).

gsplat is imported lazily and never required. It is called so that it returns what
:func:`~octosplat_surfel2d.rasterizer.rasterize_surfels` promises: the features and two depth
channels go through gsplat as colours, its world-frame normals are turned back into the camera
frame, and the depth distortion is formed from the depth channels with the identity the CPU
kernel uses, ``alpha sum w z^2 - (sum w z)^2`` (the squared form on metric depth, not gsplat's
own L1 distortion).

Where gsplat's image formation differs from the reference (the differences its agreement test is
built around, ``plugins/surfel2d/tests/test_surfel_gsplat.py``):

* the depth of a pair is the camera z of the surfel's centre, not of the ray's hit on the disk
  (gsplat's "D" channel); the two agree for disks facing the camera and differ by at most the
  disk's extent times the sine of its tilt;
* alpha is clamped at 0.999 instead of 0.99 (only pairs with ``o G > 0.99`` see it);
* the low-pass filter is centred on the centre of the disk's projected ellipse (gsplat's
  ``means2d``), not on the projected surfel centre; the two differ only for tilted disks, and the
  filter only answers for disks under about a pixel wide;
* a ray hit nearer than ``near`` is not skipped (gsplat culls by the centre's depth only);
* the screen footprint is gsplat's 3.33-sigma box, not the box from the opacity.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from octosplat.splat.rasterizer.gsplat_backend import gsplat_module
from octosplat_surfel2d.rasterizer.inputs import SurfelInputs

if TYPE_CHECKING:
    from octosplat_surfel2d.rasterizer import SurfelOutput

__all__ = ["ENTRY", "gsplat_available", "gsplat_colors", "rasterize_gsplat"]

ENTRY = "rasterization_2dgs"
"""The gsplat function this backend calls."""


def gsplat_available() -> bool:
    """True when gsplat imports and exposes ``rasterization_2dgs`` (its kernels build on first use)."""
    return gsplat_module(ENTRY) is not None


def gsplat_colors(inp: SurfelInputs, squared: bool = True) -> tuple[Tensor, Tensor]:
    """The colours gsplat composites and the surfels' camera z.

    Args:
        inp: the validated surfels.
        squared: append the centre z squared (the distortion's second moment).

    Returns:
        ([N, D + 2] features, centre z and centre z squared, or [N, D + 1] without the square;
        float32, in the autograd graph of ``means`` and ``features``), ([N] camera z of the
        centres, metres).
    """
    z = inp.means @ inp.viewmat[2, :3] + inp.viewmat[2, 3]
    depth = [z[:, None], (z * z)[:, None]] if squared else [z[:, None]]
    colors = torch.cat([inp.features, *depth], dim=1).float()
    return colors, z


def distortion_from_moments(alpha: Tensor, depth: Tensor, depth_sq: Tensor) -> Tensor:
    """[H, W] ``sum_{i<j} w_i w_j (z_i - z_j)^2`` from ``sum w`` (alpha), ``sum w z`` and
    ``sum w z^2`` (m^2; the identity ``alpha sum w z^2 - (sum w z)^2``, clamped at 0 against
    rounding)."""
    return torch.clamp(alpha * depth_sq - depth * depth, min=0.0)


def rasterize_gsplat(inp: SurfelInputs, distortion: bool = True) -> SurfelOutput:
    """Render ``inp`` (CUDA tensors) with ``gsplat.rasterization_2dgs``; returns a SurfelOutput.

    Differentiable with respect to the means, quats, scales, opacities and features, as the
    other backends. ``meta["boxes"]`` holds gsplat's screen boxes (centre +- its radii). Without
    ``distortion`` the z squared channel is not composited and the distortion is zero.
    """
    from octosplat_surfel2d.rasterizer import SurfelOutput

    gsplat = gsplat_module(ENTRY)
    if gsplat is None:
        raise RuntimeError("gsplat is not importable")
    dtype = inp.means.dtype
    n, d = inp.num_surfels, inp.features.shape[1]
    colors, z = gsplat_colors(inp, squared=distortion)
    # gsplat's surfels carry three scales; the third (the normal's) is not used by its kernels
    scales = torch.cat([inp.scales, torch.ones_like(inp.scales[:, :1])], dim=1).float()
    viewmat = inp.viewmat.float()
    renders, alphas, normals_world, _, _, _, meta = gsplat.rasterization_2dgs(
        means=inp.means.float().contiguous(),
        quats=inp.quats.float().contiguous(),
        scales=scales,
        opacities=inp.opacities.float().contiguous(),
        colors=colors.contiguous(),
        viewmats=viewmat[None],
        Ks=inp.K.float()[None],
        width=inp.width,
        height=inp.height,
        near_plane=inp.near,
        far_plane=inp.far,
        sh_degree=None,
        packed=False,
        render_mode="RGB",
        distloss=False,
    )
    renders, alpha = renders[0], alphas[0, ..., 0]
    # gsplat turns its camera-frame normals into the world frame; undo it: n_cam = R_cw n_world
    normals = torch.einsum("ij,hwj->hwi", viewmat[:3, :3], normals_world[0])
    depth = renders[..., d]
    dist = (
        distortion_from_moments(alpha, depth, renders[..., d + 1]) if distortion else torch.zeros_like(depth)
    )
    radii = meta["radii"][0]
    if radii.ndim == 1:
        radii = radii[:, None].expand(n, 2)
    means2d = meta["means2d"][0]
    visible = (radii > 0).all(dim=-1)
    with torch.no_grad():
        lo, hi = means2d.detach() - radii, means2d.detach() + radii
        boxes = torch.stack(
            [
                torch.clamp(torch.ceil(lo[:, 0] - 0.5), 0, inp.width),
                torch.clamp(torch.floor(hi[:, 0] - 0.5), -1, inp.width - 1),
                torch.clamp(torch.ceil(lo[:, 1] - 0.5), 0, inp.height),
                torch.clamp(torch.floor(hi[:, 1] - 0.5), -1, inp.height - 1),
            ],
            dim=-1,
        ).to(torch.int32)
        empty = torch.tensor([0, -1, 0, -1], dtype=torch.int32, device=boxes.device)
        boxes = torch.where(visible[:, None], boxes, empty)
    out_meta = {
        "num_visible": int(visible.sum()),
        "boxes": boxes,
        "means2d": means2d,
        "depths": z.detach().to(dtype),
    }
    return SurfelOutput(
        features=renders[..., :d].to(dtype),
        depth=depth.to(dtype),
        alpha=alpha.to(dtype),
        normals=normals.to(dtype),
        distortion=dist.to(dtype),
        meta=out_meta,
    )
