"""Slow, obvious pure-Python twins of the compiled voxel kernels (voxel_kernels.cpp).

Each function computes what its compiled twin computes, in the same order and with the same
floating-point operations: map contents, end voxels and ray voxel sequences match bit for bit
(tests/occupancy/test_kernels.py), probabilities to rounding. They are also the fallback where no
C++ compiler is available. Not for production sizes: loops run per ray and per voxel.
"""

from __future__ import annotations

import math

import numpy as np

from octosplat.occupancy.blocks import GridView
from octosplat.occupancy.sensor_model import categorical

BIG = float(np.finfo(np.float64).max)


def segment_keys(O: tuple[float, float, float], E: tuple[float, float, float]) -> list[tuple[int, int, int]]:
    """Voxels on the segment from ``O`` to ``E`` (voxel units), OctoMap's computeRayKeys order.

    The origin voxel comes first and the voxel containing ``E`` is excluded; the walk stops where
    it would leave the segment. Returns a list of integer keys (empty when both share a voxel).
    """
    cur = [math.floor(O[0]), math.floor(O[1]), math.floor(O[2])]
    end = (math.floor(E[0]), math.floor(E[1]), math.floor(E[2]))
    if cur[0] == end[0] and cur[1] == end[1] and cur[2] == end[2]:
        return []
    d = [E[a] - O[a] for a in range(3)]
    length = math.sqrt((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])
    step, tmax, tdelta = [0, 0, 0], [BIG] * 3, [BIG] * 3
    for a in range(3):
        d[a] = d[a] / length
        step[a] = 1 if d[a] > 0.0 else (-1 if d[a] < 0.0 else 0)
        if step[a] != 0:
            border = float(cur[a]) + (1.0 if step[a] > 0 else 0.0)
            tmax[a] = (border - O[a]) / d[a]
            tdelta[a] = 1.0 / abs(d[a])
    out = [tuple(cur)]
    for _ in range(int(3.0 * length) + 8):
        dim = _argmin3(tmax)
        cur[dim] += step[dim]
        tmax[dim] += tdelta[dim]
        if cur[0] == end[0] and cur[1] == end[1] and cur[2] == end[2]:
            break
        if min(min(tmax[0], tmax[1]), tmax[2]) > length:
            break
        out.append(tuple(cur))
    return out


def ray_end(O, key: tuple[int, int, int], hit: bool, R: float) -> tuple[float, float, float]:
    """End (voxel units) of an end voxel's ray: its centre for a hit, else range ``R`` towards it."""
    c = [float(key[a]) + 0.5 for a in range(3)]
    if hit:
        return (c[0], c[1], c[2])
    dv = [c[a] - O[a] for a in range(3)]
    length = math.sqrt((dv[0] * dv[0] + dv[1] * dv[1]) + dv[2] * dv[2])
    return tuple(O[a] + (dv[a] / length) * R for a in range(3))


def _argmin3(t: list[float]) -> int:
    if t[0] < t[1]:
        return 0 if t[0] < t[2] else 2
    return 1 if t[1] < t[2] else 2


def _collect(
    p: np.ndarray,
    valid: np.ndarray,
    O: np.ndarray,
    inv_res: float,
    max_range: float,
    labels: np.ndarray | None,
    conf: np.ndarray | None,
    num_classes: int,
    shared_start: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    R = max_range * inv_res
    keys: dict[tuple[int, int, int], int] = {}
    out_keys: list[tuple[int, int, int]] = []
    votes: list[list[int]] = []
    hits: list[int] = []
    n_valid = n_beyond = 0
    for idx in np.flatnonzero(valid):
        P = [float(p[idx, a]) * inv_res for a in range(3)]
        if all(abs(v) < float((1 << 20) - 2) for v in P):
            key = (math.floor(P[0]), math.floor(P[1]), math.floor(P[2]))
            r2 = 0.0
            for a in range(3):
                c = (float(key[a]) + 0.5) - O[a]
                r2 = r2 + c * c
            hit = r2 <= R * R
        else:  # too far to have a key: keyed by the voxel where its ray reaches R
            dv = [P[a] - O[a] for a in range(3)]
            scale = max(abs(v) for v in dv)
            if not (scale > 0.0 and math.isfinite(scale)):
                continue
            dv = [v / scale for v in dv]
            n = math.sqrt((dv[0] * dv[0] + dv[1] * dv[1]) + dv[2] * dv[2])
            key = tuple(math.floor(O[a] + (dv[a] / n) * R) for a in range(3))
            hit = False
        n_valid += 1
        n_beyond += not hit
        slot = keys.get(key)
        if slot is None:
            slot = keys[key] = len(out_keys)
            out_keys.append(key)
            votes.append([0] * num_classes)
            hits.append(0)
        if hit:
            hits[slot] += 1
            if labels is not None:
                w = math.floor(float(conf[idx]) * 65536.0 + 0.5) if conf is not None else 65536
                votes[slot][int(labels[idx])] += w
    m = len(out_keys)
    lo = [math.floor(O[a]) for a in range(3)]
    hi = list(lo)
    Ot = (float(O[0]), float(O[1]), float(O[2]))
    starts = np.zeros(m)
    seen_ends: set[tuple[int, int, int]] = set()
    for s, key in enumerate(out_keys):
        E = ray_end(Ot, key, hits[s] > 0, R)
        e = (math.floor(E[0]), math.floor(E[1]), math.floor(E[2]))
        for a in range(3):
            lo[a], hi[a] = min(lo[a], e[a]), max(hi[a], e[a])
        if shared_start > 0.0 and hits[s] <= 0:
            if e in seen_ends:
                starts[s] = shared_start
            seen_ends.add(e)
    stats = np.array(
        [n_valid, len(p) - n_valid, n_beyond, *(v - 1 for v in lo), *(v + 2 for v in hi)], dtype=np.int64
    )
    return (
        np.array(out_keys, dtype=np.int64).reshape(m, 3),
        np.array(votes, dtype=np.int64).reshape(m, num_classes),
        np.array(hits, dtype=np.int32),
        stats,
        starts,
    )


def frame_ends_depth(
    depth: np.ndarray,
    labels: np.ndarray | None,
    conf: np.ndarray | None,
    K: np.ndarray,
    T: np.ndarray,
    inv_res: float,
    max_range: float,
    num_classes: int,
    shared_start: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unique end voxels of a depth image and their label votes (twin of ``frame_ends_depth``).

    Args:
        depth: [H, W] float32 z-depth, metres.
        labels: [H, W] int64 class ids or None.
        conf: [H, W] float32 vote weights in [0, 1] or None (weight 1).
        K: [4] float64 fx, fy, cx, cy.
        T: [4, 4] float64 T_world_cam.
        inv_res: 1 / resolution, 1/m.
        max_range: hits only within this Euclidean range, metres.
        num_classes: C.
        shared_start: a ray cut at max range that ends in the voxel of an earlier such ray is
            walked from this fraction of its length (0: every ray whole).

    Returns:
        keys [M, 3] int64 end voxels in first-seen pixel order, votes [M, C] int64 (confidence sums in
        units of 2^-16), hits [M] int32 (points within range in each voxel), stats [9] int64 (valid,
        rejected, beyond range, then the voxel box [lo, hi) holding every ray, with a margin) and
        starts [M] float64 (the fraction of each ray its walk starts at).
    """
    H, W = depth.shape
    z32 = depth.reshape(-1)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z32) & (z32 > np.float32(0.0))
    z = np.where(valid, z32, np.float32(1.0)).astype(np.float64)
    v, u = np.divmod(np.arange(H * W, dtype=np.int64), W)
    x = ((u.astype(np.float64) + 0.5) - K[2]) / K[0] * z
    y = ((v.astype(np.float64) + 0.5) - K[3]) / K[1] * z
    o = T[:3, 3].copy()
    p = np.stack([o[a] + ((T[a, 0] * x + T[a, 1] * y) + T[a, 2] * z) for a in range(3)], axis=1)
    lab = None if labels is None else labels.reshape(-1)
    cf = None if conf is None else conf.reshape(-1)
    return _collect(p, valid, o * inv_res, inv_res, max_range, lab, cf, num_classes, shared_start)


def frame_ends_points(
    points: np.ndarray,
    origin: np.ndarray,
    labels: np.ndarray | None,
    conf: np.ndarray | None,
    inv_res: float,
    max_range: float,
    num_classes: int,
    shared_start: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`frame_ends_depth` for world points [N, 3] float64 seen from ``origin`` [3]."""
    valid = np.isfinite(points).all(axis=1)
    return _collect(
        points, valid, origin * inv_res, inv_res, max_range, labels, conf, num_classes, shared_start
    )


def _views(pool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The class log-odds [P, C] and stamp [P] int32 views of a voxel pool [P, C + 1]."""
    return pool[:, :-1], pool[:, -1].view(np.int32)


class _Allocator:
    """Allocate-on-touch of blocks, as the kernels' Allocator does (serially here)."""

    def __init__(self, grid: GridView, block_coords, alloc, logodds, stamp, prior) -> None:
        self.grid, self.coords, self.logodds, self.stamp = grid, block_coords, logodds, stamp
        self.count, self.capacity = int(alloc[0]), min(int(alloc[1]), len(block_coords))
        self.flat = grid.block_index.reshape(-1)
        self.voxels = 1 << (3 * grid.shift)
        self.prior = np.float32(prior)
        self.overflow = False

    def index(self, key: tuple[int, int, int]) -> int:
        c = self.grid.cell(key)
        if c < 0:
            return -1
        if self.flat[c] < 0:
            if self.count >= self.capacity:
                self.overflow = True
                return -1
            b = self.count
            self.count += 1
            self.coords[b] = np.array(np.unravel_index(c, self.grid.block_index.shape)) + self.grid.origin
            self.logodds[b * self.voxels : (b + 1) * self.voxels] = self.prior
            self.stamp[b * self.voxels : (b + 1) * self.voxels] = 0
            self.flat[c] = b
        return self.grid.index(key)


def apply_frame(
    origin_vox: np.ndarray,
    keys: np.ndarray,
    votes: np.ndarray,
    hits: np.ndarray,
    starts: np.ndarray,
    range_vox: float,
    grid: GridView,
    block_coords: np.ndarray,
    alloc: np.ndarray,
    pool: np.ndarray,
    visits: np.ndarray,
    params: np.ndarray,
    frame: int,
    labelled: bool,
) -> np.ndarray:
    """Hits, then free space, each voxel once per frame (twin of ``apply_frame``; edits in place).

    Blocks are allocated on first touch (in walk order here, so block ids may differ from the
    parallel kernels'; voxel contents do not).

    Args:
        origin_vox: [3] ray origin, voxel units.
        keys: [M, 3] end voxels; hits: [M] points within range in each (0: the ray stops at range).
        starts: [M] fraction of each ray's length at which its walk starts.
        range_vox: max_range in voxels.
        grid: the grid view (its block_index is edited in place).
        block_coords: [capacity, 3] int64, written for new blocks.
        alloc: [2] int64 (blocks in use, capacity), updated in place.
        pool: [P, C + 1] float32 voxels (C class log-odds, then the int32 stamp), edited in place.
        visits: the kernels' visit bitmap; unused here (a voxel stamped with ``frame`` was updated in
            this frame), so a call after an overflow also completes the frame.
        params: [6] float32 psi, phi, l_min, l_max, unlabelled increment, prior.

    Returns:
        [4] int64: voxels hit, voxels freed, hit points clipped, 1 if the pool overflowed.
    """
    psi, phi, lmin, lmax, unl, prior = (np.float32(v) for v in params)
    logodds, stamp = _views(pool)
    A = _Allocator(grid, block_coords, alloc, logodds, stamp, prior)
    C = votes.shape[1]
    fr = np.int32(frame)
    n_hit = n_free = clipped = 0
    for s in range(len(keys)):
        if hits[s] <= 0:
            continue
        key = (int(keys[s, 0]), int(keys[s, 1]), int(keys[s, 2]))
        if grid.cell(key) < 0:
            clipped += int(hits[s])
            continue
        idx = A.index(key)
        if idx < 0 or stamp[idx] == fr:
            continue
        best, top = -1, 0
        if labelled:
            for c in range(C):
                if votes[s, c] > top:
                    top, best = votes[s, c], c
        for c in range(C):
            inc = unl if best < 0 else (psi if c == best else phi)
            logodds[idx, c] = min(max(np.float32(logodds[idx, c] + inc), lmin), lmax)
        stamp[idx] = fr
        n_hit += 1
    O = (float(origin_vox[0]), float(origin_vox[1]), float(origin_vox[2]))
    for s in range(len(keys)):
        end = (int(keys[s, 0]), int(keys[s, 1]), int(keys[s, 2]))
        E = ray_end(O, end, hits[s] > 0, range_vox)
        f = float(starts[s])
        S = tuple(O[a] + (E[a] - O[a]) * f for a in range(3)) if f > 0.0 else O
        for v in segment_keys(S, E):
            idx = A.index(v)
            if idx < 0 or stamp[idx] == fr:
                continue
            stamp[idx] = fr
            for c in range(C):
                logodds[idx, c] = min(max(np.float32(logodds[idx, c] + phi), lmin), lmax)
            n_free += 1
    alloc[0] = A.count
    return np.array([n_hit, n_free, clipped, int(A.overflow)], dtype=np.int64)


def ray_walk(O, D, t_end: float):
    """Yield the voxel keys a ray from ``O`` along unit ``D`` enters within ``t_end`` (voxel units).

    The origin voxel comes first; the caller stops early by leaving the loop. Same stepping as
    ``walk_voxels`` of the kernels' ray_runs.h.
    """
    cur = [math.floor(O[0]), math.floor(O[1]), math.floor(O[2])]
    step, tm, td = [0, 0, 0], [BIG] * 3, [BIG] * 3
    for a in range(3):
        step[a] = 1 if D[a] > 0.0 else (-1 if D[a] < 0.0 else 0)
        if step[a] != 0:
            tm[a] = (float(cur[a]) + (1.0 if step[a] > 0 else 0.0) - O[a]) / D[a]
            td[a] = 1.0 / abs(D[a])
    for _ in range(int(3.0 * t_end) + 8):
        yield (cur[0], cur[1], cur[2])
        dim = _argmin3(tm)
        if tm[dim] > t_end:
            return
        cur[dim] += step[dim]
        tm[dim] += td[dim]


def cast_rays(
    origins: np.ndarray,
    dirs: np.ndarray,
    tmax: np.ndarray,
    grid: GridView,
    pool: np.ndarray,
    resolution: float,
    threshold: float,
    prior: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Walk rays (voxel units) up to their first occupied voxel or range (twin of ``cast_rays``).

    Returns:
        offsets [R + 1] int64, centres [V, 3] float64 (m), state [V] int8, p_occ [V] float64 (0.5
        for unknown voxels) and class distributions [V, 1 + C] float64 (the prior's when unknown).
    """
    logodds, stamp = _views(pool)
    C = logodds.shape[1]
    offsets = [0]
    keys: list[tuple[int, int, int]] = []
    h: list[np.ndarray] = []
    state: list[int] = []
    for r in range(len(origins)):
        for key in ray_walk(origins[r], dirs[r], float(tmax[r])):
            idx = grid.index(key)
            known = idx >= 0 and stamp[idx] > 0
            keys.append(key)
            h.append(logodds[idx].astype(np.float64) if known else np.full(C, prior))
            occupied = known and _logsumexp32(logodds[idx]) >= threshold
            state.append(1 if occupied else (0 if known else -1))
            if occupied:
                break
        offsets.append(len(keys))
    k = np.array(keys, dtype=np.int64).reshape(-1, 3)
    probs = categorical(np.array(h).reshape(-1, C))
    st = np.array(state, dtype=np.int8)
    p_occ = np.where(st >= 0, 1.0 - probs[:, 0], 0.5)
    return np.array(offsets, dtype=np.int64), (k + 0.5) * resolution, st, p_occ, probs


def _logsumexp32(h: np.ndarray) -> np.float32:
    h = h.astype(np.float32)
    top = h.max()
    return np.float32(top + np.log(np.exp(h - top).sum(dtype=np.float32)))


def voxel_states(pool: np.ndarray, idx: np.ndarray | None, n: int, threshold: float) -> np.ndarray:
    """[N] int8 UNKNOWN / FREE / OCCUPIED of the pool voxels ``idx`` (-1: unknown) or of the first ``n``.

    Occupancy is ``logsumexp`` of the class log-odds in float32, as the kernels compute it.
    """
    logodds, stamp = _views(pool)
    idx = np.arange(n) if idx is None else np.asarray(idx, dtype=np.int64)
    out = np.full(len(idx), -1, dtype=np.int8)
    ok = (idx >= 0) & (idx < len(stamp))
    ok[ok] = stamp[idx[ok]] > 0
    h = logodds[idx[ok]].astype(np.float32)
    top = h.max(axis=1, keepdims=True)
    L = top[:, 0] + np.log(np.exp(h - top).sum(axis=1, dtype=np.float32))
    out[ok] = np.where(L >= np.float32(threshold), 1, 0)
    return out
