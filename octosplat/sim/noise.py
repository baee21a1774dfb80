"""Sensor noise of the simulated camera: a stereo-like depth model and the object-level
segmentation noise of the paper. Both are deterministic functions of (seed, frame id).

Depth (:func:`stereo_depth`): range error with standard deviation ``k * z**2`` (part white,
part spatially correlated as block matching produces), missing depth where the image has too
little texture to match and where the second camera of the stereo pair cannot see the point
(occlusion boundaries), flying pixels mixed between the two sides of depth edges, and the
sensor's working range. The default ``k`` = 0.005 1/m follows the stereo relation
``sigma_z = z**2 * sigma_d / (f * B)`` for a D435/ZED2-class camera at 640x480 (subpixel error
sigma_d ~ 0.1 px, focal length f ~ 400 px, baseline B ~ 0.05 m): 1.25 mm at 0.5 m, 5 mm at 1 m.

Segmentation (:func:`object_label_noise`, defined in :mod:`octosplat.core.label_noise` so that
segmenters need not import the simulator): every object instance in a frame keeps its true
class with probability P, otherwise takes one of the other classes uniformly; the confidence is
P where the label is right and (1 - P) / (C - 1) where it is wrong.
"""

from __future__ import annotations

import numpy as np
import torch
from pydantic import Field
from scipy import ndimage
from scipy.special import ndtri

from octosplat.core.interfaces import PluginConfig
from octosplat.core.label_noise import instance_uniforms, object_label_noise
from octosplat.core.types import CameraIntrinsics

__all__ = [
    "DepthNoiseConfig",
    "correlated_field",
    "flying_pixels",
    "frame_rng",
    "instance_uniforms",
    "object_label_noise",
    "stereo_depth",
    "stereo_occlusion",
    "texture_holes",
]


class DepthNoiseConfig(PluginConfig):
    """Switches and parameters of the stereo-like depth noise."""

    enabled: bool = Field(True, description="Apply depth noise (False gives the exact rendered depth).")
    k: float = Field(
        0.005, ge=0.0, description="Range noise coefficient, 1/m: sigma_z = k * z^2 (D435/ZED2-class stereo)."
    )
    correlated: float = Field(
        0.5, ge=0.0, le=1.0, description="Share of the range-noise variance that is spatially correlated."
    )
    correlation_px: int = Field(8, ge=1, description="Correlation length of the correlated part, pixels.")
    baseline: float = Field(
        0.05, ge=0.0, description="Stereo baseline, metres; the second camera sits at +x (camera axes)."
    )
    occlusion_holes: bool = Field(True, description="Drop pixels the second stereo camera cannot see.")
    texture_dropout: bool = Field(True, description="Drop depth where the image lacks texture to match.")
    texture_threshold: float = Field(
        0.04,
        gt=0.0,
        description="Local contrast (grey-level std over mean, 7x7 window) below which matching fails.",
    )
    dropout_rate: float = Field(
        0.35, ge=0.0, le=1.0, description="Chance of a hole on a completely textureless pixel."
    )
    flying_pixels: bool = Field(True, description="Mix depths across depth edges (flying pixels).")
    flying_probability: float = Field(0.3, ge=0.0, le=1.0, description="Chance an edge pixel flies.")
    flying_between: float = Field(
        0.3,
        ge=0.0,
        le=1.0,
        description="Share of flying pixels between the surfaces (the rest take one side).",
    )
    edge_threshold: float = Field(
        0.05, gt=0.0, description="Relative depth jump in a 3x3 window that marks a depth edge."
    )
    min_depth: float = Field(0.1, ge=0.0, description="Closest measurable depth, metres.")
    max_depth: float = Field(10.0, gt=0.0, description="Farthest measurable depth, metres.")


def frame_rng(seed: int, frame_id: int, stream: int) -> np.random.Generator:
    """The generator of one noise ``stream`` of one frame: a pure function of its arguments."""
    return np.random.default_rng([abs(int(seed)), abs(int(frame_id)), int(stream)])


def correlated_field(shape: tuple[int, int], length: int, rng: np.random.Generator) -> np.ndarray:
    """[H, W] float32 standard-normal field correlated over about ``length`` pixels.

    A coarse grid of independent normals, one per ``length`` pixels, bilinearly upsampled and
    rescaled to unit variance.
    """
    H, W = shape
    gh, gw = H // length + 2, W // length + 2
    coarse = rng.standard_normal((gh, gw), dtype=np.float32)
    yy = (np.arange(H, dtype=np.float32) + 0.5) / length
    xx = (np.arange(W, dtype=np.float32) + 0.5) / length
    y0, x0 = yy.astype(np.int64), xx.astype(np.int64)
    fy, fx = (yy - y0)[:, None], (xx - x0)[None, :]
    a, b = coarse[y0][:, x0], coarse[y0][:, x0 + 1]
    c, d = coarse[y0 + 1][:, x0], coarse[y0 + 1][:, x0 + 1]
    f = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy
    # a bilinear mix of four unit normals has variance ((1-fx)^2 + fx^2)((1-fy)^2 + fy^2),
    # (2/3)^2 on average over a cell: divide by the mean standard deviation 2/3
    return f * np.float32(1.5)


def stereo_occlusion(depth: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """[H, W] bool: pixels of the reference (left) camera that the right camera cannot see.

    A left pixel u with disparity d = fx * B / z lands at u - d in the right image; it is hidden
    there when a nearer surface (larger disparity) lands on the same right pixel, and it has no
    match at all when u - d falls off the image. Pixels without depth are never flagged.
    """
    H, W = depth.shape
    valid = depth > 0
    disp = np.zeros_like(depth, dtype=np.float32)
    disp[valid] = fx * baseline / depth[valid]
    u = np.arange(W, dtype=np.float32)[None, :]
    right = np.floor(u + 0.5 - disp).astype(np.int64)
    off_image = valid & (right < 0)
    ok = valid & ~off_image
    flat = (np.arange(H)[:, None] * W + np.clip(right, 0, W - 1))[ok]
    best = torch.full((H * W,), -1.0)
    best.scatter_reduce_(0, torch.from_numpy(flat), torch.from_numpy(disp[ok]), reduce="amax")
    best_at = np.full((H, W), -1.0, np.float32)
    best_at[ok] = best.numpy()[flat]
    hidden = ok & (disp < best_at - np.maximum(1.0, 0.03 * best_at))
    return hidden | off_image


def texture_holes(rgb: np.ndarray, cfg: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """[H, W] bool: blob-shaped holes where the local texture is too weak for stereo matching.

    Texture is the local contrast, grey-level std over mean in a 7x7 window (measured at half
    resolution; matching costs such as normalised cross-correlation ignore brightness). The chance of a hole
    rises from 0 at ``texture_threshold`` to ``dropout_rate`` on a flat patch; a correlated
    random field turns the per-pixel chance into coherent blobs rather than salt noise.
    """
    H, W = rgb.shape[:2]
    h2, w2 = H // 2, W // 2
    # measured at half resolution (a 4x4 window there is about the full-resolution 7x7 one)
    g = rgb[: 2 * h2, : 2 * w2].astype(np.float32).reshape(h2, 2, w2, 2, 3).mean(axis=(1, 3, 4)) / 255.0
    m = ndimage.uniform_filter(g, 4)
    var = np.maximum(ndimage.uniform_filter(g * g, 4) - m * m, 0.0)
    contrast = np.sqrt(var) / (m + 0.02)
    p_half = cfg.dropout_rate * np.clip(1.0 - contrast / cfg.texture_threshold, 0.0, 1.0)
    p = np.zeros((H, W), np.float32)
    p[: 2 * h2, : 2 * w2] = np.repeat(np.repeat(p_half, 2, axis=0), 2, axis=1)
    field = correlated_field((H, W), 4, rng)
    with np.errstate(divide="ignore"):
        threshold = ndtri(np.clip(p, 0.0, 1.0)).astype(np.float32)
    return field < threshold


def flying_pixels(depth: np.ndarray, cfg: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """``depth`` [H, W] with edge pixels replaced by a random mix of the near and far side.

    An edge pixel is a valid pixel whose 3x3 neighbourhood (valid pixels only) spans more than
    ``edge_threshold`` relative depth; with probability ``flying_probability`` its depth becomes
    ``zmin + t * (zmax - zmin)``: with chance ``flying_between`` ``t`` is uniform in [0, 1] (a
    point hanging between the surfaces), otherwise it is 0 or 1 (the near or far side's depth
    bleeding over the edge, the matching window's edge fattening).
    """
    valid = depth > 0
    big = np.where(valid, depth, np.inf)
    small = np.where(valid, depth, -np.inf)
    zmin = ndimage.minimum_filter(big, 3)
    zmax = ndimage.maximum_filter(small, 3)
    edge = valid & ((zmax - zmin) > cfg.edge_threshold * depth)
    fly = edge & (rng.random(depth.shape, dtype=np.float32) < cfg.flying_probability)
    n = int(fly.sum())
    side = (rng.random(n) < 0.5).astype(np.float32)
    t = np.where(rng.random(n) < cfg.flying_between, rng.random(n, dtype=np.float32), side)
    out = depth.copy()
    out[fly] = zmin[fly] + t * (zmax[fly] - zmin[fly])
    return out


def stereo_depth(
    depth: np.ndarray,
    rgb: np.ndarray,
    intrinsics: CameraIntrinsics,
    cfg: DepthNoiseConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Noisy depth [H, W] float32 (0 = no measurement) from exact ``depth`` [H, W] (0 = none).

    Args:
        depth: exact z-depth, metres.
        rgb: [H, W, 3] uint8 image the stereo pair would match on (its texture decides holes).
        intrinsics: the camera (fx sets the disparity of the occlusion test).
        cfg: the noise switches and parameters.
        rng: the frame's generator.
    """
    z = depth.astype(np.float32, copy=True)
    if not cfg.enabled:
        return z
    valid = z > 0
    if cfg.occlusion_holes and cfg.baseline > 0:
        valid &= ~stereo_occlusion(z, intrinsics.fx, cfg.baseline)
    if cfg.texture_dropout:
        valid &= ~texture_holes(rgb, cfg, rng)
    if cfg.flying_pixels:
        z = flying_pixels(np.where(valid, z, 0.0).astype(np.float32), cfg, rng)
    if cfg.k > 0:
        c = cfg.correlated
        n = np.sqrt(1.0 - c) * rng.standard_normal(z.shape, dtype=np.float32)
        if c > 0:
            n += np.sqrt(c) * correlated_field(z.shape, cfg.correlation_px, rng)
        z = z + np.float32(cfg.k) * z * z * n
    valid &= (z >= cfg.min_depth) & (z <= cfg.max_depth)
    return np.where(valid, z, 0.0).astype(np.float32)
