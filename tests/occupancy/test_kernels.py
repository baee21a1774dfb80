"""The compiled voxel kernels against their pure-Python twins: identical maps and ray runs."""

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


def random_frame(rng, shape=(30, 40)):
    depth = rng.uniform(0.2, 1.8, shape).astype(np.float32)
    bad = rng.random(shape)
    depth[bad < 0.03] = np.nan
    depth[(bad >= 0.03) & (bad < 0.05)] = 0.0
    depth[(bad >= 0.05) & (bad < 0.06)] = -0.5
    depth[(bad >= 0.06) & (bad < 0.065)] = 1e25
    eye = rng.uniform(-0.3, 0.3, 3)
    T = look_at(eye, eye + rng.normal(size=3))
    labels = rng.integers(0, 3, shape)
    conf = rng.random(shape).astype(np.float32)
    return depth, T, labels, conf


def pair(**cfg):
    native = SemanticVoxelMap(SemanticVoxelConfig(**cfg))
    ref = SemanticVoxelMap(SemanticVoxelConfig(kernel="reference", **cfg))
    assert isinstance(native.kernels, NativeKernels), "the compiled kernels failed to build"
    assert isinstance(ref.kernels, ReferenceKernels)
    return native, ref


def assert_same(native, ref):
    for a, b in zip(content(native), content(ref)):
        np.testing.assert_array_equal(a, b)
    assert native.counts() == ref.counts()


@pytest.mark.parametrize("resolution", [0.05, 0.02])
def test_depth_frames_give_identical_maps(resolution):
    rng = np.random.default_rng(int(resolution * 1000))
    native, ref = pair(resolution=resolution, max_range=1.0)
    K = pinhole(40, 30)
    for i in range(3):
        depth, T, labels, conf = random_frame(rng)
        if i == 2:
            labels = conf = None  # an unlabelled frame
        a = native.integrate_depth(depth, K, T, labels, conf)
        b = ref.integrate_depth(depth, K, T, labels, conf)
        assert (a.points, a.rejected_depth, a.out_of_range, a.clipped) == (
            b.points,
            b.rejected_depth,
            b.out_of_range,
            b.clipped,
        )
    assert_same(native, ref)


def test_point_clouds_and_clipping_give_identical_maps():
    rng = np.random.default_rng(7)
    native, ref = pair(
        resolution=0.04, bounds_min=(-0.4, -0.3, -0.5), bounds_max=(0.5, 0.6, 0.4), growth="clip"
    )
    for _ in range(3):
        origin = rng.uniform(-0.2, 0.2, 3)
        pts = origin + rng.normal(size=(600, 3)) * rng.uniform(0.1, 1.2, (600, 1))
        pts[::50] = np.nan
        labels = rng.integers(0, 3, 600)
        a = native.integrate_points(pts, origin, labels)
        b = ref.integrate_points(pts, origin, labels)
        assert a.clipped == b.clipped and a.clipped > 0
    assert_same(native, ref)


def test_pool_overflow_is_completed_without_double_counting(monkeypatch):
    rng = np.random.default_rng(3)
    native, ref = pair(resolution=0.02)
    for m in (native, ref):
        monkeypatch.setattr(m.grid, "blocks_in_box", lambda lo, hi: 1)  # force the overflow path
    K = pinhole(40, 30)
    for _ in range(2):
        depth, T, labels, conf = random_frame(rng)
        native.integrate_depth(depth, K, T, labels, conf)
        ref.integrate_depth(depth, K, T, labels, conf)
    assert native.grid.num_blocks > 16
    assert_same(native, ref)


def test_ray_casts_are_identical():
    rng = np.random.default_rng(11)
    native, ref = pair(resolution=0.03)
    K = pinhole(40, 30)
    for _ in range(2):
        depth, T, labels, conf = random_frame(rng)
        native.integrate_depth(depth, K, T, labels, conf)
        ref.integrate_depth(depth, K, T, labels, conf)
    origins = rng.uniform(-0.3, 0.3, (80, 3))
    dirs = rng.normal(size=(80, 3))
    dirs[0] = [1.0, 0.0, 0.0]  # axis-aligned rays exercise the zero-step axes
    dirs[1] = [0.0, 0.0, -1.0]
    ranges = rng.uniform(0.0, 1.5, 80)
    a = native.cast(origins, dirs, ranges)
    b = ref.cast(origins, dirs, ranges)
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.centers, b.centers)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_allclose(a.p_occ, b.p_occ, atol=1e-6)
    np.testing.assert_allclose(a.class_probs, b.class_probs, atol=1e-6)


def test_state_and_frontier_kernels_match_their_references():
    rng = np.random.default_rng(5)
    native, ref = pair(resolution=0.04)
    K = pinhole(40, 30)
    for _ in range(2):
        depth, T, labels, conf = random_frame(rng)
        native.integrate_depth(depth, K, T, labels, conf)
    pool, n = native.grid.pool, native.grid.used
    idx = rng.integers(-1, n, 500)
    for args in ((pool, idx, 0), (pool, None, n)):
        np.testing.assert_array_equal(
            native.kernels.voxel_states(*args, 0.0), ref.kernels.voxel_states(*args, 0.0)
        )
    states, _ = native.dense_states()
    assert (states == 1).any() and (states == 0).any() and (states == -1).any()
    for volume in (
        states,
        rng.choice([-1, 0, 1], size=(5, 6, 7)).astype(np.int8),
        np.zeros((1, 1, 2), np.int8),
    ):
        np.testing.assert_array_equal(native.kernels.frontier_mask(volume), ref.kernels.frontier_mask(volume))
