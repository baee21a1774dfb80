"""Bit-for-bit comparison of nested map states (state_dicts of the occupancy map and backbone)."""

from __future__ import annotations

import numpy as np
import torch


def assert_same_state(a, b, path: str = "state") -> None:
    """Two state_dicts are bit-identical (tensors and arrays compared by value and dtype)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            assert_same_state(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{path}[{i}]")
    elif torch.is_tensor(a):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), path
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), path
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def canonical_voxels(state: dict) -> dict:
    """A voxel map's state_dict with its blocks in coordinate order.

    The voxel kernel allocates blocks from several threads, so two maps of the same frames may
    hold the same blocks in another order; their content per block is what must agree.
    """
    if "grid.block_coords" not in state:
        return state
    coords = np.asarray(state["grid.block_coords"])
    order = np.lexsort(coords.T[::-1]) if len(coords) else np.arange(0)
    per_block = len(state["grid.stamp"]) // max(len(coords), 1)
    voxels = (order[:, None] * per_block + np.arange(per_block)[None, :]).reshape(-1)
    out = dict(state)
    out["grid.block_coords"] = coords[order]
    out["grid.logodds"] = np.asarray(state["grid.logodds"])[voxels]
    out["grid.stamp"] = np.asarray(state["grid.stamp"])[voxels]
    return out
