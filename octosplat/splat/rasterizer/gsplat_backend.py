"""CUDA backend: renders through gsplat's ``rasterization`` (Apache-2.0, optional dependency).

gsplat is imported lazily and never required. It is called with the conventions of this package
(features + the "D" depth channel in one pass, classic mode, eps2d 0.3, no background), so it
renders what the CPU kernel renders; gsplat clamps alpha at 0.999 where the others use 0.99, which
only matters for pairs with opacity x Gaussian above 0.99.
"""

from __future__ import annotations

import functools
import logging
from typing import TYPE_CHECKING, Any

import torch

from octosplat.splat.rasterizer import constants as C
from octosplat.splat.rasterizer.inputs import RasterInputs, count_invalid, screen_non_finite

if TYPE_CHECKING:
    from octosplat.splat.rasterizer import RasterOutput

log = logging.getLogger(__name__)


@functools.cache
def gsplat_module(entry: str = "rasterization") -> Any | None:
    """The ``gsplat`` module when it imports and exposes ``entry`` (a rendering function), else
    None (the reason logged at debug level). Its CUDA kernels build on first use, not here."""
    try:
        import gsplat
    except Exception as e:  # not installed, or its CUDA build is broken
        log.debug("gsplat unavailable: %s", e)
        return None
    if not hasattr(gsplat, entry):
        log.debug("gsplat %s has no %s", getattr(gsplat, "__version__", "?"), entry)
        return None
    return gsplat


def gsplat_available() -> bool:
    """True when gsplat imports and exposes ``rasterization`` (its kernels build on first use)."""
    return gsplat_module() is not None


def gsplat_ready(entry: str = "rasterization") -> bool:
    """True when a CUDA device is present and gsplat exposes ``entry``: a backend that calls
    ``entry`` can render CUDA tensors here."""
    return torch.cuda.is_available() and gsplat_module(entry) is not None


def rasterize_gsplat(inp: RasterInputs) -> RasterOutput:
    """Render ``inp`` (CUDA tensors) with ``gsplat.rasterization``; returns a RasterOutput."""
    from octosplat.splat.rasterizer import RasterOutput

    gsplat = gsplat_module()
    if gsplat is None:
        raise RuntimeError("gsplat is not importable")
    inp = screen_non_finite(inp, geometry=True)  # gsplat itself does not screen NaN or Inf
    dtype = inp.means.dtype
    n, d = inp.num_gaussians, inp.num_channels
    means = inp.means.float()
    if inp.quats is not None:
        quats = inp.quats.float()
    else:
        quats = means.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(n, 4).contiguous()
    renders, alphas, meta = gsplat.rasterization(
        means=means,
        quats=quats,
        scales=inp.scales.float().expand(n, 3).contiguous(),
        opacities=inp.opacities.float(),
        colors=inp.features.float(),
        viewmats=inp.viewmat.float()[None],
        Ks=inp.K.float()[None],
        width=inp.width,
        height=inp.height,
        near_plane=inp.near,
        far_plane=inp.far,
        eps2d=C.EPS2D,
        sh_degree=None,
        packed=False,
        render_mode="RGB+D",
        rasterize_mode="classic",
    )
    radii = meta["radii"][0]
    if radii.ndim == 2:  # gsplat >= 1.5 gives per-axis radii
        radii = radii.amax(dim=-1)
    out_meta = {
        "radii": radii.to(torch.int32),
        "num_visible": int((radii > 0).sum()),
        "num_invalid": count_invalid(torch.zeros_like(radii, dtype=torch.bool), inp),
        "means2d": meta["means2d"][0],
        "depths": meta["depths"][0],
    }
    renders = renders[0]
    return RasterOutput(
        features=renders[..., :d].to(dtype),
        depth=renders[..., d].to(dtype),
        alpha=alphas[0, ..., 0].to(dtype),
        meta=out_meta,
    )
