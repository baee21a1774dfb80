"""The semantic voxel map on analytic cases: one ray, a wall, n hits, unlabelled frames, bad input."""

import logging

import numpy as np
import pytest
from occupancy_scenes import depth_frame, pinhole

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.interfaces import FREE, OCCUPIED, UNKNOWN, BuildContext
from octosplat.core.types import Frame, SemanticClass
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.occupancy.sensor_model import categorical, occupancy_logodds
from octosplat.plugins import get_registry

RES = 0.05
ORIGIN = np.array([0.0123, 0.0177, 0.0211])  # inside voxel (0, 0, 0), off every boundary


def centre(i, j, k, res=RES):
    return (np.array([i, j, k]) + 0.5) * res


def wall_frame(distance=0.6, labels=None, shape=(24, 32)):
    """A camera at ORIGIN looking along +x at a plane ``distance`` m ahead."""
    T = look_at(ORIGIN, ORIGIN + [1.0, 0.0, 0.0])
    depth = np.full(shape, distance, np.float32)
    lab = None if labels is None else np.full(shape, int(labels), np.int64)
    return depth_frame(depth, T, lab)


def test_registered_through_the_entry_point():
    cls = get_registry().get("occupancy", "semantic_voxels")
    m = cls(cls.Config(resolution=0.01), BuildContext())
    assert m.resolution == 0.01 and m.name == "semantic_voxels"


def test_empty_space_along_one_ray():
    m = SemanticVoxelMap(SemanticVoxelConfig())
    end = ORIGIN + [0.6, 0.0, 0.0]  # voxel (12, 0, 0)
    stats = m.integrate_points(end[None], ORIGIN)
    assert (stats.points, stats.rejected_depth, stats.out_of_range) == (1, 0, 0)
    free = m.state(np.array([centre(i, 0, 0) for i in range(12)]))
    assert np.all(free == FREE)
    assert m.state(centre(12, 0, 0)[None])[0] == OCCUPIED
    assert np.all(m.state(np.array([centre(13, 0, 0), centre(5, 1, 0), centre(-1, 0, 0)])) == UNKNOWN)
    assert m.counts() == {"free": 12, "occupied": 1, "blocks": m.grid.num_blocks}
    # one pass: occupancy log-odds is exactly phi
    p = m.class_probs(centre(3, 0, 0)[None])[0]
    assert 1.0 - p[0] == pytest.approx(1.0 / (1.0 + np.exp(0.1)), abs=1e-6)


def test_a_point_beyond_range_carves_free_space_up_to_max_range_only():
    m = SemanticVoxelMap(SemanticVoxelConfig(max_range=0.5))
    stats = m.integrate_points((ORIGIN + [2.0, 0.0, 0.0])[None], ORIGIN)
    assert stats.out_of_range == 1
    # the ray stops at 0.5 m: voxel 10 holds its end (excluded), voxels 0..9 are free
    assert np.all(m.state(np.array([centre(i, 0, 0) for i in range(10)])) == FREE)
    assert np.all(m.state(np.array([centre(i, 0, 0) for i in range(10, 41)])) == UNKNOWN)
    assert m.counts()["occupied"] == 0


def test_a_wall():
    m = SemanticVoxelMap(SemanticVoxelConfig())
    f = wall_frame(0.6, labels=SemanticClass.LEAF)
    stats = m.integrate(f)
    assert stats.points == f.depth.size and stats.rejected_depth == 0
    dense, lo = m.dense_states()
    keys = np.argwhere(dense != UNKNOWN) + lo
    states = dense[dense != UNKNOWN]
    wall_x = int(np.floor((ORIGIN[0] + 0.6) / RES))
    occ = keys[states == OCCUPIED]
    assert len(occ) > 0 and np.all(occ[:, 0] == wall_x)  # the wall is one voxel thick
    assert np.all(keys[states == FREE][:, 0] < wall_x)  # free space only in front of it
    assert np.all(keys[:, 0] <= wall_x)  # nothing behind the wall is known
    on_axis = np.array([centre(i, 0, 0) for i in range(wall_x)])
    assert np.all(m.state(on_axis) == FREE)
    wall_points = m.occupied_points(label=int(SemanticClass.LEAF))
    assert len(wall_points) == len(occ)
    assert len(m.occupied_points(label=int(SemanticClass.FRUIT))) == 0


@pytest.mark.parametrize("n", [1, 2, 5, 20, 200])
def test_probabilities_after_n_hits_equal_the_formula(n):
    cfg = SemanticVoxelConfig()
    m = SemanticVoxelMap(cfg)
    f = wall_frame(0.6, labels=SemanticClass.FRUIT)
    for _ in range(n):
        m.integrate(f)
    model = cfg.sensor_model()
    h = np.full(3, model.prior)
    h[int(SemanticClass.FRUIT)] += n * cfg.psi
    h[[0, 2]] += n * cfg.phi
    h = np.clip(h, model.l_min, model.l_max)
    wall = centre(int(np.floor((ORIGIN[0] + 0.6) / RES)), 0, 0)[None]
    np.testing.assert_allclose(m.class_probs(wall)[0], categorical(h), atol=1e-5)
    np.testing.assert_allclose(m.logodds(wall)[0], h, atol=1e-4)
    # the free voxels in front got n passes: occupancy log-odds n * phi until the clamp
    L = occupancy_logodds(m.logodds(centre(3, 0, 0)[None]))[0]
    assert L == pytest.approx(max(n * cfg.phi, model.l_min + np.log(3)), abs=1e-4)


def test_majority_label_decides_the_hit_class():
    m = SemanticVoxelMap(SemanticVoxelConfig())
    end = ORIGIN + [0.6, 0.0, 0.0]
    pts = np.repeat(end[None], 5, axis=0)
    labels = np.array([1, 2, 2, 1, 2])
    conf = np.array([0.9, 0.2, 0.3, 0.8, 0.1], np.float32)  # weighted: fruit 1.7, leaf 0.6
    m.integrate_points(pts, ORIGIN, labels, conf)
    h = m.logodds(end[None])[0]
    assert np.argmax(h) == int(SemanticClass.FRUIT)
    assert h[1] == pytest.approx(-np.log(3) + 1.0, abs=1e-6)  # one hit per voxel per frame


def test_unlabelled_frames_raise_occupancy_and_keep_the_class_distribution():
    cfg = SemanticVoxelConfig()
    m = SemanticVoxelMap(cfg)
    m.integrate(wall_frame(0.6, labels=SemanticClass.FRUIT))
    wall = centre(int(np.floor((ORIGIN[0] + 0.6) / RES)), 0, 0)[None]
    before = m.class_probs(wall)[0]
    m.integrate(wall_frame(0.6, labels=None))
    after = m.class_probs(wall)[0]
    u = cfg.sensor_model().unlabelled_hit
    np.testing.assert_allclose(after[1:] / after[1:].sum(), before[1:] / before[1:].sum(), atol=1e-6)
    L0, L1 = (np.log(p[1:].sum() / p[0]) for p in (before, after))
    assert L1 - L0 == pytest.approx(u, abs=1e-5)


def test_bad_pixels_are_ignored_and_counted():
    m = SemanticVoxelMap(SemanticVoxelConfig())
    f = wall_frame(0.6, labels=SemanticClass.LEAF)
    depth = f.depth.copy()
    depth[0, :4] = [np.nan, np.inf, 0.0, -1.0]
    depth[1, 0] = -np.inf
    depth[2, 0] = 50.0  # valid, beyond max_range: carves free space to max_range
    depth[3, :2] = [1e30, 1e-45]  # beyond MAX_DEPTH_M / subnormal: no measurement
    stats = m.integrate(
        Frame(f.rgb, depth, f.intrinsics, f.T_world_cam, labels=f.labels, confidence=f.confidence)
    )
    assert stats.rejected_depth == 7
    assert stats.out_of_range == 1
    assert stats.points == depth.size - 7
    n = m.grid.used
    assert np.all(np.isfinite(m.grid.logodds[:n]))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"T_world_cam": np.diag([1.0, 1.0, -1.0, 1.0])}, "T_world_cam"),
        ({"T_world_cam": np.eye(4) * 2.0}, "T_world_cam"),
        ({"labels": np.full((24, 32), 7)}, "labels"),
        ({"labels": np.zeros((3, 3), np.int64)}, "labels"),
        (
            {"confidence": np.full((24, 32), 1.5, np.float32), "labels": np.zeros((24, 32), np.int64)},
            "confidence",
        ),
        ({"depth": np.zeros((24, 33), np.float32)}, "intrinsics"),
        ({"depth": np.zeros((24, 32), np.int32)}, "depth"),
    ],
)
def test_malformed_arrays_name_the_field(kwargs, field):
    m = SemanticVoxelMap(SemanticVoxelConfig())
    args = {
        "depth": np.full((24, 32), 0.5, np.float32),
        "intrinsics": pinhole(32, 24),
        "T_world_cam": np.eye(4),
    }
    args.update(kwargs)
    with pytest.raises(ValidationError) as e:
        m.integrate_depth(**args)
    assert e.value.field == field


def test_points_with_bad_rows_and_bad_origin():
    m = SemanticVoxelMap(SemanticVoxelConfig())
    pts = np.array([[0.5, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [1e300, 0.0, 0.0]])
    stats = m.integrate_points(pts, ORIGIN)
    assert (stats.rejected_depth, stats.points, stats.out_of_range) == (2, 2, 1)
    with pytest.raises(ValidationError, match="origin"):
        m.integrate_points(pts, [0.0, np.nan, 0.0])
    with pytest.raises(ValidationError, match="points"):
        m.integrate_points(np.zeros((4, 2)), ORIGIN)


def test_clip_policy_counts_and_warns(caplog):
    cfg = SemanticVoxelConfig(bounds_min=(-0.2, -0.5, -0.5), bounds_max=(0.4, 0.5, 0.5), growth="clip")
    m = SemanticVoxelMap(cfg)
    with caplog.at_level(logging.WARNING):
        stats = m.integrate(wall_frame(0.6, labels=SemanticClass.LEAF))
    assert stats.clipped == stats.points  # the wall lies beyond x = 0.4
    assert "clipped" in caplog.text
    dense, lo = m.dense_states()
    keys = np.argwhere(dense != UNKNOWN) + lo
    assert len(keys) > 0 and keys[:, 0].max() < int(np.ceil(0.4 / RES))
    assert m.counts()["occupied"] == 0


def test_growth_is_limited_by_max_extent():
    m = SemanticVoxelMap(SemanticVoxelConfig(max_extent=2.0))
    m.integrate(wall_frame(0.6, labels=SemanticClass.LEAF))
    far = look_at(ORIGIN + [5.0, 0.0, 0.0], ORIGIN + [6.0, 0.0, 0.0])
    stats = m.integrate(depth_frame(np.full((24, 32), 0.6, np.float32), far, np.ones((24, 32), np.int64)))
    assert stats.clipped == stats.points
    lo, hi = m._extent
    assert np.all(hi - lo <= int(2.0 / RES))
    # a camera beyond the voxel keys a map can represent (1 mm voxels: about 1 km) is clipped,
    # never an index error; one beyond MAX_TRANSLATION_M is not a frame at all
    fine = SemanticVoxelMap(SemanticVoxelConfig(resolution=0.001))
    very_far = look_at([5e3, 0.0, 0.0], [5e3 + 1.0, 0.0, 0.0])
    stats = fine.integrate(depth_frame(np.full((24, 32), 0.6, np.float32), very_far))
    assert stats.clipped == 24 * 32
    with pytest.raises(ValidationError, match="translation"):
        depth_frame(np.full((24, 32), 0.6, np.float32), look_at([1e9, 0.0, 0.0], [1e9 + 1.0, 0.0, 0.0]))


def test_checkpoint_round_trip_is_numpy_only():
    m = SemanticVoxelMap(SemanticVoxelConfig())
    m.integrate(wall_frame(0.6, labels=SemanticClass.FRUIT))
    m.integrate(wall_frame(0.45, labels=SemanticClass.LEAF))
    state = m.state_dict()
    for v in state.values():
        assert isinstance(v, (np.ndarray, int, float, str, dict))
    fresh = SemanticVoxelMap(SemanticVoxelConfig())
    fresh.load_state_dict(state)
    probe = np.random.default_rng(0).uniform([-0.1, -0.3, -0.3], [0.8, 0.3, 0.3], (500, 3))
    np.testing.assert_array_equal(fresh.state(probe), m.state(probe))
    np.testing.assert_allclose(fresh.class_probs(probe), m.class_probs(probe))
    fresh.integrate(wall_frame(0.6, labels=SemanticClass.FRUIT))  # keeps working after a restore
    with pytest.raises(ValidationError, match="resolution"):
        SemanticVoxelMap(SemanticVoxelConfig(resolution=0.01)).load_state_dict(state)


def test_fine_resolution_baseline_is_a_config_away():
    m = SemanticVoxelMap(SemanticVoxelConfig(resolution=0.01))
    m.integrate(wall_frame(0.6, labels=SemanticClass.FRUIT))
    occ = m.occupied_points()
    assert len(occ) > 0
    np.testing.assert_allclose(occ[:, 0], np.floor((ORIGIN[0] + 0.6) / 0.01) * 0.01 + 0.005)
    # storage: 16 bytes per voxel in use, so a whole 3 m x 1.5 m x 2 m row at 0.01 m needs < 256 MB
    used = m.grid.used
    assert m.grid.pool[:used].nbytes == 16 * used
    row_voxels = (3.0 / 0.01) * (1.5 / 0.01) * (2.0 / 0.01)
    assert row_voxels * (m.memory_bytes() / used) < 256e6
