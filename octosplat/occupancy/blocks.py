"""Blocked sparse voxel storage: a dense grid of block ids over the map's extent and pools of voxels.

Only blocks that a ray has touched hold memory (``B^3`` voxels of ``C`` float32 log-odds and an
int32 stamp each, interleaved so one voxel is one cache access), so 0.01 m over a whole crop row
fits in a few hundred MB. This module stores and looks up; it knows nothing about sensor models.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

KEY_LIMIT = (1 << 20) - 2
"""Largest |voxel key| per axis the kernels accept (they pack three keys into one int64)."""


@dataclass
class GridView:
    """What the kernels need of the grid: block ids, their placement and the clip box.

    Attributes:
        block_index: [gx, gy, gz] int32 block id per grid cell, -1 where not allocated.
        origin: [3] int64 block coordinates of grid cell (0, 0, 0).
        shift: log2 of the block size B.
        lo: [3] int64 first voxel key inside the clip box.
        hi: [3] int64 first voxel key past the clip box.
    """

    block_index: np.ndarray
    origin: np.ndarray
    shift: int
    lo: np.ndarray
    hi: np.ndarray

    @property
    def meta(self) -> np.ndarray:
        """[10] int64 packed as the kernels read it: origin, shift, lo, hi."""
        return np.concatenate([self.origin, [self.shift], self.lo, self.hi]).astype(np.int64)

    def cell(self, key: tuple[int, int, int]) -> int:
        """Flat grid cell of one voxel key, -1 outside the clip box."""
        if any(key[a] < self.lo[a] or key[a] >= self.hi[a] for a in range(3)):
            return -1
        gy, gz = self.block_index.shape[1:]
        b = [(key[a] >> self.shift) - int(self.origin[a]) for a in range(3)]
        return (b[0] * gy + b[1]) * gz + b[2]

    def index(self, key: tuple[int, int, int]) -> int:
        """Pool index of one voxel key: -1 outside the clip box, -2 when its block is absent."""
        c = self.cell(key)
        if c < 0:
            return -1
        block = int(self.block_index.reshape(-1)[c])
        if block < 0:
            return -2
        m = (1 << self.shift) - 1
        local = ((((key[0] & m) << self.shift) + (key[1] & m)) << self.shift) + (key[2] & m)
        return (block << (3 * self.shift)) + local


class BlockGrid:
    """Blocks of ``B^3`` voxels, each voxel with ``C`` class log-odds and a stamp.

    Voxel ``(i, j, k)`` covers ``[i, i + 1) * resolution`` along x (and so on): keys are
    ``floor(coordinate / resolution)``, the same alignment as OctoMap's keys. Pool index of a voxel:
    ``block_id * B^3 + ((i % B) * B + j % B) * B + k % B``.

    Attributes:
        block_size: B, voxels per block edge (a power of two).
        num_classes: C.
        prior: class log-odds a new voxel starts with.
        origin: [3] int64 block coordinates of grid cell (0, 0, 0).
        block_index: [gx, gy, gz] int32 block ids (-1: none).
        count: number of allocated blocks (ids 0 .. count - 1).
        block_coords: [capacity, 3] int64 block coordinates of each block id (rows < count in use).
        pool: [capacity * B^3, C + 1] float32 per voxel: C class log-odds, then the stamp's bits.
        visits: [capacity * B^3 / 64] int64 scratch bitmap of the voxels one frame has updated.
        logodds: [capacity * B^3, C] float32 view of the class log-odds in ``pool``.
        stamp: [capacity * B^3] int32 view: frame that last updated each voxel (0: never, unknown).
    """

    def __init__(self, block_size: int, num_classes: int, prior: float) -> None:
        if block_size < 4 or block_size & (block_size - 1):
            raise ValueError(f"block_size must be a power of two >= 4, got {block_size}")
        self.block_size = block_size
        self.shift = block_size.bit_length() - 1
        self.num_classes = num_classes
        self.prior = np.float32(prior)
        self.origin = np.zeros(3, dtype=np.int64)
        self.block_index = np.full((0, 0, 0), -1, dtype=np.int32)
        self.count = 0
        self.block_coords = np.zeros((0, 3), dtype=np.int64)
        self.pool = np.zeros((0, num_classes + 1), dtype=np.float32)
        self.visits = np.zeros(0, dtype=np.int64)

    @property
    def logodds(self) -> np.ndarray:
        """[capacity * B^3, C] float32 view of the class log-odds."""
        return self.pool[:, : self.num_classes]

    @property
    def stamp(self) -> np.ndarray:
        """[capacity * B^3] int32 view of the stamps (last frame that updated a voxel; 0: unknown)."""
        return self.pool[:, self.num_classes].view(np.int32)

    # -- extent ------------------------------------------------------------------------------
    @property
    def voxels_per_block(self) -> int:
        """B^3."""
        return self.block_size**3

    @property
    def num_blocks(self) -> int:
        """Number of allocated blocks."""
        return self.count

    @property
    def capacity(self) -> int:
        """Blocks the pools can hold before they grow."""
        return len(self.block_coords)

    @property
    def is_empty(self) -> bool:
        """True before any block grid exists."""
        return self.block_index.size == 0

    def key_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The grid's extent as voxel keys ``[lo, hi)`` ([3] int64 each)."""
        lo = self.origin * self.block_size
        return lo, lo + np.array(self.block_index.shape, dtype=np.int64) * self.block_size

    def cover(self, lo: np.ndarray, hi: np.ndarray, margin: int = 2) -> None:
        """Grow the grid so it contains voxel keys ``[lo, hi)``, with ``margin`` spare blocks."""
        b_lo = np.floor_divide(lo, self.block_size)
        b_hi = np.floor_divide(hi - 1, self.block_size) + 1
        if not self.is_empty:
            cur_lo, cur_hi = self.origin, self.origin + np.array(self.block_index.shape)
            if np.all(b_lo >= cur_lo) and np.all(b_hi <= cur_hi):
                return
            b_lo = np.minimum(b_lo - margin, cur_lo)
            b_hi = np.maximum(b_hi + margin, cur_hi)
        else:
            b_lo, b_hi = b_lo - margin, b_hi + margin
        index = np.full(tuple(int(v) for v in b_hi - b_lo), -1, dtype=np.int32)
        if self.num_blocks:
            rel = self.block_coords[: self.count] - b_lo
            index[rel[:, 0], rel[:, 1], rel[:, 2]] = np.arange(self.num_blocks, dtype=np.int32)
        self.origin = b_lo.astype(np.int64)
        self.block_index = index

    def view(self, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> GridView:
        """The kernels' view, clipped to voxel keys ``[lo, hi)`` (default: the whole grid)."""
        g_lo, g_hi = self.key_box()
        lo = g_lo if lo is None else np.maximum(lo, g_lo)
        hi = g_hi if hi is None else np.minimum(hi, g_hi)
        return GridView(self.block_index, self.origin, self.shift, lo.astype(np.int64), hi.astype(np.int64))

    # -- allocation ----------------------------------------------------------------------------
    def reserve(self, extra_blocks: int) -> None:
        """Grow the pools (at least doubling) so ``extra_blocks`` more blocks fit.

        New capacity is only reserved, not written: the kernels initialise a block when they
        allocate it, so untouched capacity costs no physical memory.
        """
        need = self.count + max(0, int(extra_blocks))
        if need <= self.capacity:
            return
        cap = max(need, 2 * self.capacity, 16)
        V, n = self.voxels_per_block, self.count
        coords = np.empty((cap, 3), dtype=np.int64)
        pool = np.empty((cap * V, self.num_classes + 1), dtype=np.float32)
        visits = np.zeros(cap * V // 64, dtype=np.int64)
        coords[:n] = self.block_coords[:n]
        pool[: n * V] = self.pool[: n * V]
        visits[: n * V // 64] = self.visits[: n * V // 64]
        self.block_coords, self.pool, self.visits = coords, pool, visits

    def blocks_in_box(self, lo: np.ndarray, hi: np.ndarray) -> int:
        """Number of blocks overlapping voxel keys ``[lo, hi)`` (an upper bound for one frame's needs)."""
        b_lo = np.floor_divide(lo, self.block_size)
        b_hi = np.floor_divide(hi - 1, self.block_size) + 1
        return int(np.prod(np.maximum(b_hi - b_lo, 0)))

    def allocate_block(self, cell: int) -> int:
        """Allocate the block of flat grid cell ``cell`` (prior, stamp 0); returns its id, -1 if full."""
        flat = self.block_index.reshape(-1)
        if flat[cell] >= 0:
            return int(flat[cell])
        if self.count >= self.capacity:
            return -1
        b = self.count
        self.count += 1
        self.block_coords[b] = np.array(np.unravel_index(cell, self.block_index.shape)) + self.origin
        V = self.voxels_per_block
        self.logodds[b * V : (b + 1) * V] = self.prior
        self.stamp[b * V : (b + 1) * V] = 0
        flat[cell] = b
        return b

    # -- lookups -------------------------------------------------------------------------------
    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """[N] int64 pool index of voxel keys [N, 3] (-1 where no block holds them)."""
        keys = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
        out = np.full(len(keys), -1, dtype=np.int64)
        if self.is_empty or len(keys) == 0:
            return out
        b = (keys >> self.shift) - self.origin
        dims = np.array(self.block_index.shape)
        inside = np.all((b >= 0) & (b < dims), axis=1)
        bi = b[inside]
        block = self.block_index[bi[:, 0], bi[:, 1], bi[:, 2]].astype(np.int64)
        m = self.block_size - 1
        k = keys[inside]
        local = ((((k[:, 0] & m) << self.shift) + (k[:, 1] & m)) << self.shift) + (k[:, 2] & m)
        out[inside] = np.where(block >= 0, (block << (3 * self.shift)) + local, -1)
        return out

    def pool_keys(self) -> np.ndarray:
        """[num_blocks * B^3, 3] int64 voxel key of every pool entry in use."""
        B, s = self.block_size, self.shift
        local = np.arange(self.voxels_per_block, dtype=np.int64)
        offs = np.stack([local >> (2 * s), (local >> s) & (B - 1), local & (B - 1)], axis=1)
        return (self.block_coords[: self.count, None, :] * B + offs[None, :, :]).reshape(-1, 3)

    @property
    def used(self) -> int:
        """Number of pool entries in use (num_blocks * B^3)."""
        return self.num_blocks * self.voxels_per_block

    def nbytes(self) -> int:
        """Bytes of the block index and the blocks in use (reserved, untouched capacity excluded)."""
        V = self.voxels_per_block
        used = self.count * (V * (4 * self.num_classes + 4) + 24)
        return int(self.block_index.nbytes + used)

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Numpy arrays that restore the storage (pools trimmed to the blocks in use)."""
        return {
            "block_size": self.block_size,
            "origin": self.origin.copy(),
            "grid_shape": np.array(self.block_index.shape, dtype=np.int64),
            "block_coords": self.block_coords[: self.count].copy(),
            "logodds": self.logodds[: self.used].copy(),
            "stamp": self.stamp[: self.used].copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; raises ValueError on inconsistent arrays."""
        coords = np.asarray(state["block_coords"], dtype=np.int64).reshape(-1, 3)
        n = len(coords) * self.voxels_per_block
        logodds = np.asarray(state["logodds"], dtype=np.float32)
        stamp = np.asarray(state["stamp"], dtype=np.int32)
        if int(state["block_size"]) != self.block_size:
            raise ValueError(f"block_size {state['block_size']} != {self.block_size}")
        if logodds.shape != (n, self.num_classes) or stamp.shape != (n,):
            raise ValueError(
                f"pools of shape {logodds.shape}/{stamp.shape} do not match {len(coords)} blocks"
            )
        shape = tuple(int(v) for v in np.asarray(state["grid_shape"]).reshape(3))
        origin = np.asarray(state["origin"], dtype=np.int64).reshape(3)
        rel = coords - origin
        if len(coords) and (rel.min() < 0 or np.any(rel.max(axis=0) >= shape)):
            raise ValueError("block coordinates lie outside the saved grid")
        self.origin = origin
        self.block_index = np.full(shape, -1, dtype=np.int32)
        self.block_index[rel[:, 0], rel[:, 1], rel[:, 2]] = np.arange(len(coords), dtype=np.int32)
        self.count = len(coords)
        self.block_coords = coords.copy()
        self.pool = np.empty((n, self.num_classes + 1), dtype=np.float32)
        self.visits = np.zeros(n // 64, dtype=np.int64)
        self.logodds[:] = logodds
        self.stamp[:] = stamp


class GridUndo:
    """What one undoable update changes in a :class:`BlockGrid`, to put it back bit for bit.

    Blocks allocated during the update are dropped again on :meth:`restore` (the block count and
    the grid cells they took are reset); blocks that existed before are restored from pre-images
    that :meth:`keep_box` copies before the update writes them. The grid's own growth
    (:meth:`BlockGrid.cover` replaces the block index; :meth:`BlockGrid.reserve` the pools) is
    undone too. Only the pre-images cost memory: one frame's box of existing blocks.
    """

    def __init__(self, grid: BlockGrid) -> None:
        self.grid = grid
        self.origin = grid.origin.copy()
        self.block_index = grid.block_index
        self.count = grid.count
        self._kept: list[tuple[np.ndarray, np.ndarray]] = []

    def keep_box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Copy the existing blocks overlapping voxel keys ``[lo, hi)`` ([3] int64 each) before they
        are written."""
        g = self.grid
        if g.is_empty or g.count == 0:
            return
        dims = np.array(g.block_index.shape, dtype=np.int64)
        b_lo = np.maximum(np.floor_divide(lo, g.block_size) - g.origin, 0)
        b_hi = np.minimum(np.floor_divide(np.asarray(hi) - 1, g.block_size) + 1 - g.origin, dims)
        if np.any(b_hi <= b_lo):
            return
        ids = g.block_index[b_lo[0] : b_hi[0], b_lo[1] : b_hi[1], b_lo[2] : b_hi[2]].ravel()
        ids = ids[(ids >= 0) & (ids < self.count)].astype(np.int64)
        if len(ids):
            self._kept.append((ids, self._blocks()[ids].copy()))

    def touched(self) -> np.ndarray:
        """[K] int64 ids of the blocks the update may have written (kept or allocated)."""
        kept = [ids for ids, _ in self._kept]
        new = np.arange(self.count, self.grid.count, dtype=np.int64)
        return np.unique(np.concatenate([*kept, new])) if kept else new

    def _blocks(self) -> np.ndarray:
        """[capacity, B^3, C + 1] view of the pool, one row per block."""
        g = self.grid
        return g.pool.reshape(g.capacity, g.voxels_per_block, g.num_classes + 1)

    def restore(self) -> None:
        """Put the grid back as it was when this record was made."""
        g = self.grid
        blocks = self._blocks()
        for ids, rows in reversed(self._kept):
            blocks[ids] = rows
        index = self.block_index
        index[index >= self.count] = -1  # cells of blocks allocated during the update
        g.block_index, g.origin, g.count = index, self.origin.copy(), self.count
        self._kept = []
