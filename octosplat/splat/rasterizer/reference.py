"""Slow, obvious pure-PyTorch rasterizer: the specification the fast kernels are tested against.

Projects every Gaussian with the EWA Jacobian, evaluates every visible Gaussian at every pixel
(in row chunks), sorts by depth and composites front to back with gsplat's rules. Autograd gives
the gradients; it runs in float32 or float64 on any device. Not for production sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from octosplat.splat.rasterizer import constants as C
from octosplat.splat.rasterizer.inputs import RasterInputs

#: Pixel x Gaussian elements evaluated at once by the dense compositor.
CHUNK_ELEMENTS: int = 1 << 21


@dataclass
class Projection:
    """Screen-space Gaussians.

    Attributes:
        means2d: [N, 2] projected centres, px (pixel (u, v) has its centre at u + 0.5, v + 0.5).
        conics: [N, 3] inverse 2D covariance (a, b, c) = (inv[0,0], inv[0,1], inv[1,1]), 1/px^2.
        depths: [N] camera z of the centres, metres.
        radii: [N, 2] int32 half extents of the screen box (x, y), px; 0 where culled.
        visible: [N] bool, False for culled Gaussians.
        invalid: [N] bool, True where a parameter was not finite (those are culled too).
    """

    means2d: Tensor
    conics: Tensor
    depths: Tensor
    radii: Tensor
    visible: Tensor
    invalid: Tensor


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """[N, 4] wxyz quaternions (any norm > 0) -> [N, 3, 3] rotation matrices."""
    w, x, y, z = (quats / quats.norm(dim=-1, keepdim=True)).unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(quats.shape[:-1] + (3, 3))


def project(inp: RasterInputs) -> Projection:
    """EWA projection of the Gaussians in ``inp`` (gsplat's pinhole model and culling rules)."""
    means, quats, opac = inp.means, inp.quats, inp.opacities
    n = means.shape[0]
    scales = inp.scales.expand(n, 3)
    finite = torch.isfinite(means).all(-1) & torch.isfinite(scales).all(-1) & torch.isfinite(opac)
    if quats is not None:
        finite &= torch.isfinite(quats).all(-1) & (quats.detach().square().sum(-1) > 1e-24)
    # Replace bad rows by harmless values so that no NaN reaches the (masked) gradients.
    keep = finite[:, None]
    means = torch.where(keep, means, torch.zeros_like(means))
    scales = torch.where(keep, scales, torch.ones_like(scales))
    if quats is not None:
        quats = torch.where(
            keep, quats, torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=means.dtype, device=means.device)
        )
    R, t = inp.viewmat[:3, :3], inp.viewmat[:3, 3]
    fx, fy, cx, cy = inp.K[0, 0], inp.K[1, 1], inp.K[0, 2], inp.K[1, 2]
    mean_c = means @ R.T + t
    z_raw = mean_c[:, 2]
    in_depth = (z_raw >= inp.near) & (z_raw <= inp.far)
    z = torch.where(in_depth, z_raw, torch.ones_like(z_raw))
    x, y = mean_c[:, 0], mean_c[:, 1]
    if quats is None:
        cov = torch.diag_embed(scales * scales)
    else:
        M = quat_to_rotmat(quats) * scales[:, None, :]
        cov = M @ M.transpose(1, 2)
    cov_c = R @ cov @ R.T
    w, h = inp.width, inp.height
    tan_x, tan_y = 0.5 * w / fx, 0.5 * h / fy
    lim_xp, lim_xn = (w - cx) / fx + C.JACOBIAN_FOV_MARGIN * tan_x, cx / fx + C.JACOBIAN_FOV_MARGIN * tan_x
    lim_yp, lim_yn = (h - cy) / fy + C.JACOBIAN_FOV_MARGIN * tan_y, cy / fy + C.JACOBIAN_FOV_MARGIN * tan_y
    tx = z * torch.minimum(lim_xp, torch.maximum(-lim_xn, x / z))
    ty = z * torch.minimum(lim_yp, torch.maximum(-lim_yn, y / z))
    J = torch.zeros(n, 2, 3, dtype=means.dtype, device=means.device)
    J[:, 0, 0] = fx / z
    J[:, 0, 2] = -fx * tx / (z * z)
    J[:, 1, 1] = fy / z
    J[:, 1, 2] = -fy * ty / (z * z)
    cov2d = J @ cov_c @ J.transpose(1, 2)
    a = cov2d[:, 0, 0] + C.EPS2D
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + C.EPS2D
    det = a * c - b * b
    pos_def = det > 0
    det_safe = torch.where(pos_def, det, torch.ones_like(det))
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], dim=-1)
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)
    with torch.no_grad():
        o = opac.detach()
        bright = o >= C.ALPHA_THRESHOLD
        extent = torch.sqrt(2.0 * torch.log(torch.clamp(o, min=C.ALPHA_THRESHOLD) / C.ALPHA_THRESHOLD))
        extent = torch.clamp(extent, max=C.EXTENT_CAP)
        rx = torch.ceil(extent * torch.sqrt(torch.clamp(a.detach(), min=0)))
        ry = torch.ceil(extent * torch.sqrt(torch.clamp(c.detach(), min=0)))
        m2 = means2d.detach()
        on_image = (m2[:, 0] + rx > 0) & (m2[:, 0] - rx < w) & (m2[:, 1] + ry > 0) & (m2[:, 1] - ry < h)
        visible = finite & in_depth & pos_def & bright & ((rx > 0) | (ry > 0)) & on_image
        radii = torch.stack([rx, ry], dim=-1).to(torch.int32) * visible[:, None]
    depths = torch.where(finite, z_raw, torch.zeros_like(z_raw))  # camera z, also of culled ones
    return Projection(means2d, conics, depths, radii, visible, ~finite)


def _composite_pixels(
    py: Tensor, px: Tensor, means2d: Tensor, conics: Tensor, opac: Tensor, channels: Tensor
) -> tuple[Tensor, Tensor]:
    """Composite depth-sorted Gaussians over the pixels (px, py) -> ([P, Dc] sums, [P] alpha)."""
    dx = means2d[None, :, 0] - px[:, None]
    dy = means2d[None, :, 1] - py[:, None]
    sigma = 0.5 * (conics[None, :, 0] * dx * dx + conics[None, :, 2] * dy * dy) + conics[None, :, 1] * dx * dy
    alpha = torch.clamp(opac[None, :] * torch.exp(-sigma), max=C.MAX_ALPHA)
    alpha = torch.where((sigma >= 0) & (alpha >= C.ALPHA_THRESHOLD), alpha, torch.zeros_like(alpha))
    t_after = torch.cumprod(1.0 - alpha, dim=1)
    t_before = torch.cat([torch.ones_like(t_after[:, :1]), t_after[:, :-1]], dim=1)
    weights = torch.where(t_after > C.TRANSMITTANCE_MIN, alpha * t_before, torch.zeros_like(alpha))
    return weights @ channels, weights.sum(dim=1)


def composite(proj: Projection, opacities: Tensor, features: Tensor, width: int, height: int) -> tuple:
    """Dense front-to-back compositing of the visible Gaussians.

    Returns:
        (features [H, W, D], depth [H, W], alpha [H, W]): sum_i w_i f_i, sum_i w_i z_i and
        sum_i w_i with w_i = alpha_i T_i.
    """
    dtype, device = features.dtype, features.device
    idx = torch.nonzero(proj.visible).reshape(-1)
    idx = idx[torch.sort(proj.depths.detach()[idx], stable=True).indices]
    means2d, conics = proj.means2d[idx], proj.conics[idx]
    opac = opacities[idx]
    channels = torch.cat([features[idx], proj.depths[idx, None]], dim=1)
    # pixel chunks of at most CHUNK_ELEMENTS pixel x Gaussian pairs (checkpointed under autograd)
    pixels_per_chunk = max(1, CHUNK_ELEMENTS // max(1, idx.numel()))
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device) + 0.5,
        torch.arange(width, dtype=dtype, device=device) + 0.5,
        indexing="ij",
    )
    py_all, px_all = ys.reshape(-1), xs.reshape(-1)
    sums, alphas = [], []
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (means2d, conics, opac, channels))
    for p0 in range(0, height * width, pixels_per_chunk):
        args = (py_all[p0 : p0 + pixels_per_chunk], px_all[p0 : p0 + pixels_per_chunk], means2d, conics, opac,
                channels)  # fmt: skip
        if grad:
            s, a = checkpoint(_composite_pixels, *args, use_reentrant=False)
        else:
            s, a = _composite_pixels(*args)
        sums.append(s)
        alphas.append(a)
    out = torch.cat(sums, dim=0).reshape(height, width, -1)
    alpha = torch.cat(alphas, dim=0).reshape(height, width)
    return out[..., :-1], out[..., -1], alpha
