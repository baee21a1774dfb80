"""The free-space carve where rays crowd: the compiled two-pass carve against the per-voxel reference.

The compiled kernel claims voxels in a visit bitmap during the walks and updates the pool in one pass
afterwards; the reference updates every voxel as its walk reaches it. Dense, fine-resolution frames
(most voxels near the camera are crossed by hundreds of rays) must give the same map either way, on
one thread or several, and through a pool overflow.
"""

import numpy as np
import pytest
from occupancy_scenes import pinhole

from octosplat.core.geometry import look_at
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.occupancy.kernels import NativeKernels, ReferenceKernels


def content(m: SemanticVoxelMap):
    """Voxel keys, class log-odds and stamps of every allocated voxel, sorted by key."""
    keys = m.grid.pool_keys()
    n = m.grid.used
    order = np.lexsort(keys.T[::-1])
    return keys[order], m.grid.logodds[:n][order], m.grid.stamp[:n][order]


def crowded_frame(rng, shape=(30, 40)):
    """A wall 0.2-0.45 m away with holes to far space (rays cut at range) and invalid pixels."""
    depth = rng.uniform(0.2, 0.45, shape).astype(np.float32)
    far = rng.random(shape) < 0.3
    depth[far] = rng.uniform(0.7, 3.0, far.sum())
    depth[rng.random(shape) < 0.05] = np.nan
    eye = rng.uniform(-0.05, 0.05, 3)
    T = look_at(eye, eye + np.array([0.0, 1.0, 0.0]) + rng.normal(scale=0.3, size=3))
    labels = rng.integers(0, 3, shape)
    return depth, T, labels


def integrate_all(m, frames, K):
    return [m.integrate_depth(d, K, T, lab) for d, T, lab in frames]


@pytest.mark.parametrize("threads", [1, 2])
def test_crowded_fine_frames_match_the_reference(threads):
    rng = np.random.default_rng(5)
    K = pinhole(40, 30, 70.0)
    frames = [crowded_frame(rng) for _ in range(2)]
    cfg = dict(resolution=0.01, max_range=0.6)
    native = SemanticVoxelMap(SemanticVoxelConfig(num_threads=threads, **cfg))
    ref = SemanticVoxelMap(SemanticVoxelConfig(kernel="reference", **cfg))
    assert isinstance(native.kernels, NativeKernels), "the compiled kernels failed to build"
    assert isinstance(ref.kernels, ReferenceKernels)
    integrate_all(native, frames, K)
    integrate_all(ref, frames, K)
    counts = native.counts()
    assert counts["free"] > 20 * counts["occupied"] > 0  # the carve dominates, as in real frames
    for a, b in zip(content(native), content(ref)):
        np.testing.assert_array_equal(a, b)
    assert counts == ref.counts()


def test_threads_and_overflow_do_not_change_the_carve(monkeypatch):
    rng = np.random.default_rng(9)
    K = pinhole(40, 30, 70.0)
    frames = [crowded_frame(rng) for _ in range(3)]
    cfg = dict(resolution=0.01, max_range=0.6)
    maps = [SemanticVoxelMap(SemanticVoxelConfig(num_threads=t, **cfg)) for t in (1, 2, 2)]
    monkeypatch.setattr(maps[2].grid, "blocks_in_box", lambda lo, hi: 1)  # grow mid-frame, call again
    stats = [integrate_all(m, frames, K) for m in maps]
    assert maps[2].grid.num_blocks > 16
    for m, s in zip(maps[1:], stats[1:]):
        assert [x.points for x in s] == [x.points for x in stats[0]]
        for a, b in zip(content(m), content(maps[0])):
            np.testing.assert_array_equal(a, b)
        assert m.counts() == maps[0].counts()
