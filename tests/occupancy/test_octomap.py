"""The OctoMap reference (real pyoctomap): its adapter, and agreement of our labels with OctoMap's."""

import numpy as np
import pytest
from occupancy_scenes import greenhouse_frames, plant_row, row_poses

from octosplat.core.interfaces import FREE, OCCUPIED, UNKNOWN
from octosplat.core.types import CameraIntrinsics, SemanticClass
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.occupancy.octomap_map import OctoMapConfig, OctoMapOccupancy
from octosplat.plugins import get_registry


@pytest.fixture(scope="module")
def row_frames():
    K = CameraIntrinsics.from_fov(160, 120, 60.0)
    scene = plant_row(0)
    return [scene.render(K, T, i) for i, T in enumerate(row_poses(6, seed=2))]


@pytest.fixture(scope="module")
def sim_frames():
    return greenhouse_frames(6)


def agreement(frames, resolution, **options):
    """Fraction of voxels observed by either map whose UNKNOWN/FREE/OCCUPIED labels agree."""
    cfg = SemanticVoxelConfig(resolution=resolution, **options)
    ours = SemanticVoxelMap(cfg)
    ref = OctoMapOccupancy(OctoMapConfig.matched_to(cfg))
    for f in frames:
        ours.integrate(f)
        ref.integrate(f)
    dense, lo = ours.dense_states()
    ours_known = np.argwhere(dense != UNKNOWN) + lo
    ref_known = np.floor(ref.leaves()[0] / resolution).astype(np.int64)
    keys = np.unique(np.concatenate([ours_known, ref_known]), axis=0)
    a, b = ours.state_of_keys(keys), ref.state_of_keys(keys)
    assert (a == OCCUPIED).sum() > 50 and (a == FREE).sum() > 500  # a real scan, not an empty one
    return float((a == b).mean()), ours, ref


def test_matched_settings_follow_the_semantic_model():
    cfg = SemanticVoxelConfig()
    m = OctoMapConfig.matched_to(cfg)
    assert m.prob_hit == pytest.approx(1 / (1 + np.exp(-np.log((np.e + 2 * np.exp(-0.1)) / 3))))
    assert m.prob_miss == pytest.approx(1 / (1 + np.exp(0.1)))
    assert m.clamp_max > 0.9999 and m.clamp_min < 1e-4 * 3.1
    tree = OctoMapOccupancy(m).tree
    assert tree.getProbMissLog() == pytest.approx(-0.1, abs=1e-6)


@pytest.mark.parametrize("resolution", [0.05, 0.02])
def test_labels_agree_with_octomap_on_plant_row_scans(row_frames, resolution):
    frac, _, _ = agreement(row_frames, resolution)
    assert frac >= 0.99


@pytest.mark.parametrize("resolution", [0.05, 0.02])
def test_labels_agree_with_octomap_on_the_simulated_greenhouse(sim_frames, resolution):
    frac, _, _ = agreement(sim_frames, resolution)
    assert frac >= 0.99


def test_walking_every_ray_whole_gives_octomaps_free_space(sim_frames):
    frac, _, _ = agreement(sim_frames, 0.05, shared_ray_start=0.0)
    assert frac >= 0.999


@pytest.mark.slow
def test_labels_agree_with_octomap_at_the_baseline_resolution(row_frames):
    frac, _, _ = agreement(row_frames, 0.01)
    assert frac >= 0.99


def test_octomap_adapter_implements_the_interface(row_frames):
    cls = get_registry().get("occupancy", "octomap")
    m = cls(cls.Config(resolution=0.05))
    stats = m.integrate(row_frames[0])
    assert stats.points == int(row_frames[0].valid_depth_mask().sum())
    occ = m.occupied_points()
    assert len(occ) > 0 and np.all(m.state(occ) == OCCUPIED)
    fruit = m.occupied_points(label=int(SemanticClass.FRUIT))
    assert len(fruit) < len(occ)
    p = m.class_probs(occ[:20])
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    assert np.all(p[:, 0] < 0.5)
    assert np.all(m.state(np.array([[50.0, 50.0, 50.0], [np.nan, 0, 0]])) == UNKNOWN)
    c = row_frames[0].camera_center
    runs = m.cast(c[None], row_frames[0].T_world_cam[:3, 2][None], 1.0)
    assert runs.num_rays == 1 and runs.state[0] == FREE
    assert m.collides(np.array([[50.0, 50.0, 50.0]]))[0] and not m.collides(c[None])[0]
    assert m.frontiers().ndim == 2
    restored = cls(cls.Config(resolution=0.05))
    restored.load_state_dict(m.state_dict())
    probe = np.concatenate([occ, m.leaves()[0][::7]])
    np.testing.assert_array_equal(restored.state(probe), m.state(probe))
