"""Frontier voxels on a dense state volume and their voxel-grid clustering into frontier centroids.

Works on any map that can export UNKNOWN / FREE / OCCUPIED states as a dense block; it does not
read maps itself.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter

from octosplat.core.interfaces import FREE, OCCUPIED, UNKNOWN


def frontier_mask(states: np.ndarray) -> np.ndarray:
    """[X, Y, Z] bool: FREE voxels with an OCCUPIED and an UNKNOWN voxel among their 26 neighbours.

    Args:
        states: [X, Y, Z] int8 UNKNOWN / FREE / OCCUPIED; everything outside the volume counts as
            UNKNOWN.
    """
    states = np.asarray(states)
    if states.ndim != 3:
        raise ValueError(f"states must be [X, Y, Z], got shape {states.shape}")
    occupied = (states == OCCUPIED).view(np.uint8)
    unknown = (states == UNKNOWN).view(np.uint8)
    near_occupied = maximum_filter(occupied, size=3, mode="constant", cval=0)
    near_unknown = maximum_filter(unknown, size=3, mode="constant", cval=1)
    return (states == FREE) & (near_occupied > 0) & (near_unknown > 0)


def cluster_centroids(points: np.ndarray, cell_size: float, min_points: int = 1) -> np.ndarray:
    """Voxel-grid clustering: [M, 3] mean of the points in each occupied cell of a grid.

    Args:
        points: [N, 3] float64 positions, metres.
        cell_size: grid cell edge, metres.
        min_points: cells with fewer points are dropped (isolated frontier noise).

    Returns:
        [M, 3] float64 centroids, ordered by cell (x, then y, then z).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros((0, 3))
    cells = np.floor(points / cell_size).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, points)
    keep = counts >= min_points
    return sums[keep] / counts[keep, None]
