"""Slow, obvious pure-PyTorch surfel rasterizer: the specification the CPU kernel is tested against.

Every surfel in the depth range is intersected with every pixel's ray (in pixel chunks), sorted
by the camera z of its centre and composited front to back. Autograd gives the gradients; it
runs in float32 or float64 on any device. Not for production sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from octosplat.splat.rasterizer.reference import quat_to_rotmat
from octosplat_surfel2d.rasterizer import constants as C
from octosplat_surfel2d.rasterizer.inputs import SurfelInputs

#: Pixel x surfel (x surfel, for the distortion's pairs) elements evaluated at once.
CHUNK_ELEMENTS: int = 1 << 21


@dataclass
class SurfelProjection:
    """Surfels in camera and screen space.

    Attributes:
        transmats: [N, 3, 3] ray transform ``T = K' [s_u t_u, s_v t_v, p]`` (camera-frame
            tangents scaled, camera-frame centre ``p``, ``K'`` the pixel intrinsics): the
            homogeneous pixel of local point (u, v) is ``T (u, v, 1)``; rows T_u, T_v, T_w.
        means2d: [N, 2] projected centres, px (pixel (i, j) has its centre at i + 0.5, j + 0.5).
        normals: [N, 3] unit normals in the camera frame, flipped to face the camera.
        depths: [N] camera z of the centres, metres (the compositing order).
        boxes: [N, 4] int32 inclusive pixel box (x0, x1, y0, y1) holding every pixel the surfel
            can reach with alpha >= ALPHA_THRESHOLD; empty (x0 > x1) where culled.
        in_range: [N] bool, centre z in [near, far] and opacity >= ALPHA_THRESHOLD: the surfels
            this reference renders (at every pixel, ignoring the boxes).
        visible: [N] bool, ``in_range`` and a box that holds a pixel: what the kernel renders.
    """

    transmats: Tensor
    means2d: Tensor
    normals: Tensor
    depths: Tensor
    boxes: Tensor
    in_range: Tensor
    visible: Tensor


def intrinsics_matrix(K: Tensor) -> Tensor:
    """[3, 3] ``K'`` = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] from ``K`` (skew ignored)."""
    out = torch.zeros_like(K)
    out[0, 0], out[0, 2], out[1, 1], out[1, 2], out[2, 2] = K[0, 0], K[0, 2], K[1, 1], K[1, 2], 1.0
    return out


@torch.no_grad()
def screen_boxes(
    T: Tensor, means2d: Tensor, opacities: Tensor, width: int, height: int, near: float
) -> Tensor:
    """[N, 4] int32 pixel boxes (x0, x1, y0, y1), inclusive, clipped to the image.

    The disk ``u^2 + v^2 <= r^2`` with ``r^2 = 2 ln(o / ALPHA_THRESHOLD)`` holds every hit whose
    alpha reaches the threshold; its image is an ellipse whose bounding box follows from the dual
    conic ``T diag(r^2, r^2, -1) T^T``. The filter reaches ``r / sqrt(FILTER_INV_SQUARE)`` px
    around the centre. A disk reaching nearer than ``near`` gets the whole image.
    """
    o = torch.clamp(opacities, min=C.ALPHA_THRESHOLD)
    r2 = 2.0 * torch.log(o / C.ALPHA_THRESHOLD)
    Tu, Tv, Tw = T[:, 0], T[:, 1], T[:, 2]
    ww = Tw[:, 0] ** 2 + Tw[:, 1] ** 2
    c22 = r2 * ww - Tw[:, 2] ** 2
    c02 = r2 * (Tu[:, 0] * Tw[:, 0] + Tu[:, 1] * Tw[:, 1]) - Tu[:, 2] * Tw[:, 2]
    c12 = r2 * (Tv[:, 0] * Tw[:, 0] + Tv[:, 1] * Tw[:, 1]) - Tv[:, 2] * Tw[:, 2]
    c00 = r2 * (Tu[:, 0] ** 2 + Tu[:, 1] ** 2) - Tu[:, 2] ** 2
    c11 = r2 * (Tv[:, 0] ** 2 + Tv[:, 1] ** 2) - Tv[:, 2] ** 2
    bounded = Tw[:, 2] - torch.sqrt(r2 * ww) >= near
    safe22 = torch.where(bounded, c22, -torch.ones_like(c22))
    xc, yc = c02 / safe22, c12 / safe22
    hx = torch.sqrt(torch.clamp(c02 * c02 - c00 * safe22, min=0)) / -safe22
    hy = torch.sqrt(torch.clamp(c12 * c12 - c11 * safe22, min=0)) / -safe22
    hf = torch.sqrt(r2 / C.FILTER_INV_SQUARE)
    pad = C.BOX_PAD
    xlo = torch.minimum(xc - hx, means2d[:, 0] - hf) - pad
    xhi = torch.maximum(xc + hx, means2d[:, 0] + hf) + pad
    ylo = torch.minimum(yc - hy, means2d[:, 1] - hf) - pad
    yhi = torch.maximum(yc + hy, means2d[:, 1] + hf) + pad
    big = 1e9
    xlo, ylo = torch.where(bounded, xlo, -big), torch.where(bounded, ylo, -big)
    xhi, yhi = torch.where(bounded, xhi, big), torch.where(bounded, yhi, big)
    x0 = torch.clamp(torch.ceil(xlo - 0.5), 0, width)
    x1 = torch.clamp(torch.floor(xhi - 0.5), -1, width - 1)
    y0 = torch.clamp(torch.ceil(ylo - 0.5), 0, height)
    y1 = torch.clamp(torch.floor(yhi - 0.5), -1, height - 1)
    return torch.stack([x0, x1, y0, y1], dim=-1).to(torch.int32)


def project(inp: SurfelInputs) -> SurfelProjection:
    """Ray transforms, centres, normals, depths and boxes of the surfels in ``inp``."""
    R_cw, t = inp.viewmat[:3, :3], inp.viewmat[:3, 3]
    p = inp.means @ R_cw.T + t
    Rc = R_cw @ quat_to_rotmat(inp.quats)  # columns: t_u, t_v, n in the camera frame
    tu = Rc[:, :, 0] * inp.scales[:, 0:1]
    tv = Rc[:, :, 1] * inp.scales[:, 1:2]
    T = intrinsics_matrix(inp.K) @ torch.stack([tu, tv, p], dim=-1)
    z = p[:, 2]
    means2d = T[:, :2, 2] / z[:, None]
    n = Rc[:, :, 2]
    facing = torch.where((n * p).sum(-1).detach() > 0, -1.0, 1.0).to(n.dtype)
    normals = n * facing[:, None]
    with torch.no_grad():
        in_range = (z >= inp.near) & (z <= inp.far) & (inp.opacities >= C.ALPHA_THRESHOLD)
        boxes = screen_boxes(
            T.detach(), means2d.detach(), inp.opacities.detach(), inp.width, inp.height, inp.near
        )
        visible = in_range & (boxes[:, 0] <= boxes[:, 1]) & (boxes[:, 2] <= boxes[:, 3])
        boxes = torch.where(visible[:, None], boxes, torch.tensor([0, -1, 0, -1], dtype=torch.int32))
    return SurfelProjection(T, means2d, normals, z, boxes, in_range, visible)


def _composite_pixels(
    py: Tensor,
    px: Tensor,
    T: Tensor,
    means2d: Tensor,
    opac: Tensor,
    channels: Tensor,
    near: float,
    distortion: bool,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Composite the depth-sorted surfels over pixel centres (px, py).

    Returns:
        ([P, Dc] sum w f, [P] sum w z, [P] sum w, [P] distortion sum_{i<j} w_i w_j (z_i - z_j)^2).
    """
    Tu, Tv, Tw = T[None, :, 0], T[None, :, 1], T[None, :, 2]  # [1, M, 3]
    k = px[:, None, None] * Tw - Tu  # the pixel's x-plane in local homogeneous coordinates
    l = py[:, None, None] * Tw - Tv  # its y-plane
    h = torch.linalg.cross(k, l, dim=-1)  # their intersection: the hit (u, v, 1) up to scale
    hit = h[..., 2] != 0
    hz = torch.where(hit, h[..., 2], torch.ones_like(h[..., 2]))
    u, v = h[..., 0] / hz, h[..., 1] / hz
    rho3d = u * u + v * v
    dx = means2d[None, :, 0] - px[:, None]
    dy = means2d[None, :, 1] - py[:, None]
    rho2d = C.FILTER_INV_SQUARE * (dx * dx + dy * dy)
    on_disk = hit & (rho3d <= rho2d)  # else the low-pass filter answers, at the centre's depth
    rho = torch.where(on_disk, rho3d, rho2d)
    z = torch.where(on_disk, u * Tw[..., 0] + v * Tw[..., 1] + Tw[..., 2], Tw[..., 2].expand_as(u))
    alpha = torch.clamp(opac[None, :] * torch.exp(-0.5 * rho), max=C.MAX_ALPHA)
    alpha = torch.where((z >= near) & (alpha >= C.ALPHA_THRESHOLD), alpha, torch.zeros_like(alpha))
    t_after = torch.cumprod(1.0 - alpha, dim=1)
    t_before = torch.cat([torch.ones_like(t_after[:, :1]), t_after[:, :-1]], dim=1)
    w = torch.where(t_after > C.TRANSMITTANCE_MIN, alpha * t_before, torch.zeros_like(alpha))
    if distortion:
        dz = z[:, :, None] - z[:, None, :]
        dist = 0.5 * (w[:, :, None] * w[:, None, :] * dz * dz).sum(dim=(1, 2))
    else:
        dist = torch.zeros_like(w[:, 0])
    return w @ channels, (w * z).sum(dim=1), w.sum(dim=1), dist


def composite(
    proj: SurfelProjection,
    opacities: Tensor,
    features: Tensor,
    width: int,
    height: int,
    near: float,
    distortion: bool = True,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Dense front-to-back compositing of the surfels in range, every pixel, every surfel.

    Returns:
        (features [H, W, D], depth [H, W] sum w z, alpha [H, W] sum w, normals [H, W, 3] sum w n,
        distortion [H, W] sum_{i<j} w_i w_j (z_i - z_j)^2, zero when ``distortion`` is False).
    """
    dtype, device = features.dtype, features.device
    idx = torch.nonzero(proj.in_range).reshape(-1)
    idx = idx[torch.sort(proj.depths.detach()[idx], stable=True).indices]
    T, means2d, opac = proj.transmats[idx], proj.means2d[idx], opacities[idx]
    channels = torch.cat([features[idx], proj.normals[idx]], dim=1)
    m = max(1, idx.numel())
    per_chunk = max(1, CHUNK_ELEMENTS // (m * (m if distortion else 1) + 8 * m))
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device) + 0.5,
        torch.arange(width, dtype=dtype, device=device) + 0.5,
        indexing="ij",
    )
    py_all, px_all = ys.reshape(-1), xs.reshape(-1)
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (T, means2d, opac, channels))
    parts: list[tuple[Tensor, ...]] = []
    for p0 in range(0, height * width, per_chunk):
        args = (py_all[p0 : p0 + per_chunk], px_all[p0 : p0 + per_chunk], T, means2d, opac, channels, near,
                distortion)  # fmt: skip
        parts.append(
            checkpoint(_composite_pixels, *args, use_reentrant=False) if grad else _composite_pixels(*args)
        )
    ch, depth, alpha, dist = (torch.cat(p, dim=0) for p in zip(*parts))
    ch = ch.reshape(height, width, -1)
    d = features.shape[1]
    return (
        ch[..., :d],
        depth.reshape(height, width),
        alpha.reshape(height, width),
        ch[..., d:],
        dist.reshape(height, width),
    )
