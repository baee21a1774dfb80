"""Sphere and swept-sphere (segment) collision queries against occupied and unknown voxels.

Generic over maps: the caller passes a function that returns the state of voxel keys. A sphere
collides when any voxel it overlaps is not FREE (unknown space is treated as an obstacle).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import FREE

StateOfKeys = Callable[[np.ndarray], np.ndarray]
"""Maps voxel keys [N, 3] int64 to their states [N] int8."""

_PAIRS_PER_CHUNK = 1 << 20


def check_points(points: np.ndarray, name: str) -> np.ndarray:
    """``points`` as [N, 3] float64, or a ValidationError naming ``name``."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1 and pts.shape == (3,):
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValidationError(name, f"shape {pts.shape}", "[N, 3] points in metres")
    return pts


def spheres_touch(
    state_of_keys: StateOfKeys, points: np.ndarray, radius: float, resolution: float
) -> np.ndarray:
    """[N] bool: whether a sphere of ``radius`` m at each of ``points`` [N, 3] overlaps a non-FREE voxel.

    Exact for boxes: a voxel counts when its closest point lies within ``radius`` of the centre.
    Non-finite points always collide.
    """
    pts = check_points(points, "points")
    if not np.isfinite(radius) or radius < 0:
        raise ValidationError("radius", radius, "a finite radius >= 0 in metres")
    out = np.ones(len(pts), dtype=bool)
    finite = np.isfinite(pts).all(axis=1)
    idx = np.flatnonzero(finite)
    if len(idx) == 0:
        return out
    r_vox = radius / resolution
    n = int(np.ceil(r_vox))
    ax = np.arange(-n, n + 1, dtype=np.int64)
    offsets = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
    chunk = max(1, _PAIRS_PER_CHUNK // len(offsets))
    for s in range(0, len(idx), chunk):
        sel = idx[s : s + chunk]
        p = pts[sel] / resolution
        base = np.floor(p).astype(np.int64)
        cand = base[:, None, :] + offsets[None, :, :]
        gap = np.maximum(np.maximum(cand - p[:, None, :], 0.0), p[:, None, :] - (cand + 1))
        inside = (gap * gap).sum(axis=-1) <= r_vox * r_vox
        rows, cols = np.nonzero(inside)
        blocked = state_of_keys(cand[rows, cols]) != FREE
        hit = np.zeros(len(sel), dtype=bool)
        np.logical_or.at(hit, rows[blocked], True)
        out[sel] = hit
    return out


def segments_touch(
    state_of_keys: StateOfKeys,
    starts: np.ndarray,
    ends: np.ndarray,
    radius: float,
    resolution: float,
) -> np.ndarray:
    """[N] bool: whether a sphere of ``radius`` swept from ``starts`` [N, 3] to ``ends`` [N, 3] collides.

    The segment is sampled every ``resolution / 4`` and each sample tests a sphere of
    ``radius + resolution / 8``, so every point of the swept sphere is covered: the check is
    conservative by at most an eighth of a voxel and never misses a voxel the sweep crosses.
    """
    a = check_points(starts, "starts")
    b = check_points(ends, "ends")
    if a.shape != b.shape:
        raise ValidationError("ends", f"shape {b.shape}", f"the shape of starts {a.shape}")
    spacing = resolution / 4.0
    out = np.zeros(len(a), dtype=bool)
    lengths = np.linalg.norm(b - a, axis=1)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(lengths)
    out[bad] = True
    good = np.flatnonzero(~bad)
    if len(good) == 0:
        return out
    counts = np.ceil(lengths[good] / spacing).astype(np.int64) + 1
    seg = np.repeat(np.arange(len(good)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    t = (np.arange(counts.sum()) - first) / np.maximum(counts[seg] - 1, 1)
    samples = a[good][seg] * (1.0 - t[:, None]) + b[good][seg] * t[:, None]
    hit = spheres_touch(state_of_keys, samples, radius + spacing / 2.0, resolution)
    per_segment = np.zeros(len(good), dtype=bool)
    np.logical_or.at(per_segment, seg[hit], True)
    out[good] = per_segment
    return out
