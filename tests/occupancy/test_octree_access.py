"""The ``octomap`` map's compiled read-outs of OctoMap's nodes against pyoctomap's own API and the
Python ray walk: voxel log-odds, leaves, ray casts, and the map's queries on either backend."""

import numpy as np
import pytest
from occupancy_scenes import plant_row, row_poses
from pydantic import ValidationError

from octosplat.core.interfaces import FREE, OCCUPIED, UNKNOWN
from octosplat.core.types import CameraIntrinsics, SemanticClass
from octosplat.occupancy.octomap_map import (
    OctoMapConfig,
    OctoMapOccupancy,
    merge_semantic_hits,
    merge_semantic_hits_reference,
)
from octosplat.occupancy.octree_access import NativeOctree, ReferenceOctree, get_octree_access


@pytest.fixture(scope="module")
def frames():
    K = CameraIntrinsics.from_fov(96, 72, 60.0)
    scene = plant_row(1)
    return [scene.render(K, T, i) for i, T in enumerate(row_poses(4, seed=3))]


@pytest.fixture(scope="module")
def maps(frames):
    """The same frames in a native and a reference map; OctoMap's default clamps, each frame twice,
    so free space reaches the clamp and OctoMap prunes it into larger leaves."""
    out = {}
    for kind in ("native", "reference"):
        m = OctoMapOccupancy(OctoMapConfig(resolution=0.04, kernel=kind))
        for f in frames + frames:
            m.integrate(f)
        out[kind] = m
    assert isinstance(out["native"].access, NativeOctree)
    assert isinstance(out["reference"].access, ReferenceOctree)
    return out


def test_the_tree_holds_pruned_leaves(maps):
    tree = maps["native"].tree
    sizes = [leaf.getSize() for leaf in tree.begin_leafs()]
    assert max(sizes) > 1.5 * 0.04  # the read-outs below meet pruned nodes, not only finest leaves


def test_logodds_of_keys_match_pyoctomaps_search(maps):
    m = maps["native"]
    known = m.point_keys(m.leaves()[0])
    rng = np.random.default_rng(1)
    keys = np.concatenate(
        [
            known[rng.choice(len(known), 400)],
            rng.integers(known.min(axis=0) - 5, known.max(axis=0) + 5, size=(600, 3)),
            [[40000, 0, 0], [-32769, 0, 0], [-32768, 0, 0], [0, 0, 32767]],  # out of and at the key range
        ]
    )
    ours = NativeOctree().logodds(m.tree, keys)
    ref = ReferenceOctree().logodds(m.tree, keys)
    assert np.isnan(ref).sum() > 100 and (~np.isnan(ref)).sum() > 400
    np.testing.assert_array_equal(ours, ref)  # NaN where unknown in both, equal floats elsewhere


def test_leaves_match_pyoctomaps_leaf_iterator(maps):
    m = maps["native"]
    k1, v1 = NativeOctree().leaves(m.tree, m.resolution)
    k2, v2 = ReferenceOctree().leaves(m.tree, m.resolution)
    assert len(k1) > 1000
    np.testing.assert_array_equal(k1, k2)
    np.testing.assert_array_equal(v1, v2)


def test_states_agree_with_octomaps_get_labels(maps):
    m = maps["native"]
    lo, hi = m.leaves()[0].min(axis=0) - 0.1, m.leaves()[0].max(axis=0) + 0.1
    pts = np.random.default_rng(2).uniform(lo, hi, size=(3000, 3))
    pts = np.floor(pts / m.resolution) * m.resolution + 0.013  # inside a voxel, off its borders
    labels = m.tree.getLabels(pts)
    ours = m.state(pts)
    assert {UNKNOWN, FREE, OCCUPIED} <= set(ours.tolist())
    np.testing.assert_array_equal(ours, labels.astype(np.int8))


def random_rays(m, n, seed):
    """Rays from random points, half of them aimed at occupied voxels, some axis-aligned, ranges
    0 to 1.2 m."""
    rng = np.random.default_rng(seed)
    centres = m.leaves()[0]
    lo, hi = centres.min(axis=0), centres.max(axis=0)
    o = rng.uniform(lo - 0.2, hi + 0.2, size=(n, 3))
    d = rng.normal(size=(n, 3))
    occ = m.occupied_points()
    aim = occ[rng.choice(len(occ), n // 2)] + rng.normal(scale=0.02, size=(n // 2, 3))
    d[n // 2 :] = aim - o[n // 2 :]
    d[: n // 8, 1:] = 0.0  # along +-x: two direction components exactly zero
    d[n // 8 : n // 4, 2] = 0.0
    t = rng.uniform(0.0, 1.2, size=n)
    t[:4] = 0.0
    return o, d, t


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_cast_matches_the_python_ray_walk(maps, seed):
    native, reference = maps["native"], maps["reference"]
    o, d, t = random_rays(native, 300, seed)
    a, b = native.cast(o, d, t), reference.cast(o, d, t)
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.centers, b.centers)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_allclose(a.p_occ, b.p_occ, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.class_probs, b.class_probs, rtol=0, atol=1e-12)
    assert (a.state == OCCUPIED).sum() > 20 and (a.state == FREE).sum() > 500 and (a.state == UNKNOWN).any()
    ends = a.offsets[1:][np.diff(a.offsets) > 0] - 1
    assert np.all(a.state[np.setdiff1d(np.arange(len(a.state)), ends)] != OCCUPIED)  # stops at the first


def test_queries_agree_on_both_backends(maps, frames):
    native, reference = maps["native"], maps["reference"]
    pts = np.concatenate([native.leaves()[0][::5], [[np.nan, 0.0, 0.0], [400.0, 0.0, 0.0]]])
    np.testing.assert_array_equal(native.state(pts), reference.state(pts))
    np.testing.assert_allclose(native.class_probs(pts), reference.class_probs(pts), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(native.occupancy_probability(pts), reference.occupancy_probability(pts))
    fruit = int(SemanticClass.FRUIT)
    np.testing.assert_array_equal(native.occupied_points(fruit), reference.occupied_points(fruit))
    np.testing.assert_array_equal(native.frontier_voxels(), reference.frontier_voxels())
    c = frames[0].camera_center
    assert not native.collides(c[None])[0] and native.collides(np.array([[50.0, 0.0, 0.0]]))[0]
    sa, sb = native.state_dict(), reference.state_dict()
    for key in ("centres", "logodds", "semantic_keys", "semantic_logodds"):
        np.testing.assert_array_equal(sa[key], sb[key])


def test_numpy_discretised_insertion_builds_pyoctomaps_tree(maps):
    """The native map reduces end points to voxel centres itself; the reference lets pyoctomap and
    OctoMap discretise: the trees and the semantic layers must be the same."""
    a, b = maps["native"], maps["reference"]
    ka, va = a.access.leaves(a.tree, a.resolution)
    kb, vb = b.access.leaves(b.tree, b.resolution)
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(va, vb)
    np.testing.assert_array_equal(a._sem_keys, b._sem_keys)
    np.testing.assert_array_equal(a._sem_h, b._sem_h)
    assert a.tree.getNumLeafNodes() == b.tree.getNumLeafNodes()


def test_semantic_merge_matches_the_re_sorting_reference():
    rng = np.random.default_rng(4)
    keys, h = np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.float32)
    for step in range(6):
        hit = np.unique(rng.integers(0, 400 if step < 4 else 100, size=150))  # later: only known keys
        inc = rng.choice([-0.1, 1.0], size=(len(hit), 3)).astype(np.float32)
        k1, h1 = merge_semantic_hits(keys, h, hit, inc, -1.0986, -9.2, 9.2)
        k2, h2 = merge_semantic_hits_reference(keys, h, hit, inc, -1.0986, -9.2, 9.2)
        np.testing.assert_array_equal(k1, k2)
        np.testing.assert_array_equal(h1, h2)
        assert h1 is not h
        keys, h = k1, h1
    assert len(keys) > 300 and np.all(np.diff(keys) > 0)


def test_leaves_follow_the_tree_after_each_frame(frames):
    m = OctoMapOccupancy(OctoMapConfig(resolution=0.05))
    m.integrate(frames[0])
    first = m.leaves()[0]
    first[:] = 0.0  # callers get copies
    m.integrate(frames[1])
    keys, values = m.access.leaves(m.tree, m.resolution)
    centres, logodds = m.leaves()
    np.testing.assert_array_equal(centres, (keys + 0.5) * m.resolution)
    np.testing.assert_array_equal(logodds, values)
    assert len(centres) > len(first)  # the second view added voxels: not the first frame's cache


def test_an_empty_map_is_unknown_everywhere():
    m = OctoMapOccupancy(OctoMapConfig(resolution=0.02))
    runs = m.cast(np.zeros((3, 3)), np.eye(3), 0.1)
    assert np.all(runs.state == UNKNOWN) and np.all(runs.p_occ == 0.5)
    np.testing.assert_array_equal(np.diff(runs.offsets), [6, 6, 6])
    assert len(m.leaves()[0]) == 0 and np.all(m.state(np.ones((2, 3))) == UNKNOWN)


def test_backend_choice_is_validated():
    assert isinstance(get_octree_access("reference"), ReferenceOctree)
    with pytest.raises(ValidationError, match="kernel"):
        OctoMapConfig.model_validate({"kernel": "fast"})


def test_rollback_puts_the_tree_and_the_semantic_layer_back(frames):
    cfg = OctoMapConfig(resolution=0.04, prob_hit=0.65, clamp_min=0.2)
    m, twin = OctoMapOccupancy(cfg), OctoMapOccupancy(cfg)
    for f in frames[:2]:
        m.integrate(f)
        twin.integrate(f)
    before = m.state_dict()
    m.begin_update()
    m.integrate(frames[2])
    assert len(m.leaves()[0]) > len(before["centres"])
    m.rollback_update()
    after = m.state_dict()
    for key in ("centres", "logodds", "semantic_keys", "semantic_logodds"):
        np.testing.assert_array_equal(after[key], before[key])
    assert m.tree.getProbHit() == pytest.approx(0.65) and m.tree.getClampingThresMin() == pytest.approx(0.2)
    m.begin_update()
    m.integrate(frames[3])
    m.commit_update()
    twin.integrate(frames[3])
    probe = np.concatenate([twin.leaves()[0], m.leaves()[0]])
    np.testing.assert_array_equal(m.state(probe), twin.state(probe))
    np.testing.assert_array_equal(m.class_probs(probe), twin.class_probs(probe))
    with pytest.raises(RuntimeError, match="without begin_update"):
        m.rollback_update()
    assert m.nonfinite_fields() == []
    m._sem_h[0, 1] = np.nan
    assert m.nonfinite_fields() == ["semantic_logodds"]
