"""UVC and OSAMCEP on constructed maps, their ray grids, and how reliably they rank candidates."""

import numpy as np
import pytest
from occupancy_scenes import depth_frame, plant_row, row_poses
from scipy.stats import spearmanr

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.interfaces import BuildContext
from octosplat.core.types import CameraIntrinsics, SemanticClass, Target, Viewpoint
from octosplat.gains import OSAMCEP, UVC
from octosplat.gains.rays import FieldOfView, camera_rays, plane_grid
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.occupancy.sensor_model import categorical, entropy
from octosplat.plugins import get_registry

RES = 0.05
ORIGIN = np.array([0.0123, 0.0177, 0.0211])
FORWARD = look_at(ORIGIN, ORIGIN + [1.0, 0.0, 0.0])


def wall_map(n_frames=1, distance=0.5, label=SemanticClass.FRUIT):
    m = SemanticVoxelMap(SemanticVoxelConfig(resolution=RES))
    f = depth_frame(np.full((48, 64), distance, np.float32), FORWARD, np.full((48, 64), int(label)))
    for _ in range(n_frames):
        m.integrate(f)
    return m


def test_registered_and_fov_from_the_pipeline_camera():
    reg = get_registry()
    assert {"uvc", "osamcep"} <= set(reg.names("gain"))
    K = CameraIntrinsics.from_fov(640, 480, 90.0)
    g = reg.get("gain", "uvc")(UVC.Config(), BuildContext(intrinsics=K))
    fov = g.field_of_view()
    assert fov.x_max == pytest.approx(1.0) and fov.y_max == pytest.approx(0.75)
    assert UVC(UVC.Config()).field_of_view().x_max == pytest.approx(np.tan(np.deg2rad(30.0)))
    assert UVC(UVC.Config(hfov_deg=90, vfov_deg=60)).field_of_view().y_max == pytest.approx(
        np.tan(np.deg2rad(30))
    )


def test_solid_angles_of_a_ray_grid_add_up_to_the_field_of_view():
    fov = FieldOfView.from_degrees(60.0, 45.0)
    plane, area = plane_grid(fov.x_min, fov.x_max, fov.y_min, fov.y_max, 200, 150)
    dirs, omega = camera_rays(FORWARD, plane, area)
    # solid angle of a rectangular pyramid with half-angles a, b: 4 asin(sin a sin b)
    assert omega.sum() == pytest.approx(4 * np.arcsin(np.sin(np.pi / 6) * np.sin(np.pi / 8)), rel=1e-4)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    np.testing.assert_allclose(
        dirs.mean(axis=0) / np.linalg.norm(dirs.mean(axis=0)), [1.0, 0.0, 0.0], atol=1e-9
    )


def test_uvc_on_an_empty_map_counts_the_frustum():
    m = SemanticVoxelMap(SemanticVoxelConfig(resolution=RES))
    vp = [Viewpoint(FORWARD)]
    # volume weighting: the unknown voxels in a pyramid of solid angle omega out to R: omega R^3 / 3
    g = UVC(UVC.Config(hfov_deg=60, vfov_deg=45, max_range=1.0))
    omega = 4 * np.arcsin(np.sin(np.pi / 6) * np.sin(np.pi / 8))
    assert g.score(m, vp)[0] == pytest.approx(omega * 1.0**3 / 3 / RES**3, rel=0.08)
    # ray weighting: each ray counts the voxels it enters within range, 1 + the planes it crosses
    g = UVC(UVC.Config(hfov_deg=60, vfov_deg=45, max_range=1.0, weighting="ray", min_rays=5, max_rays=5))
    fov = g.field_of_view()
    plane, area = plane_grid(fov.x_min, fov.x_max, fov.y_min, fov.y_max, 5, 5)
    dirs, _ = camera_rays(FORWARD, plane, area)
    a, b = np.floor(ORIGIN / RES), np.floor((ORIGIN + dirs * 1.0) / RES)
    assert g.score(m, vp)[0] == np.sum(1 + np.abs(b - a).sum(axis=1))


def test_uvc_counts_only_what_lies_before_the_first_occupied_voxel():
    empty = SemanticVoxelMap(SemanticVoxelConfig(resolution=RES))
    m = wall_map(distance=0.5)
    g = UVC(UVC.Config(hfov_deg=50, vfov_deg=40))
    looking_at_wall = [Viewpoint(FORWARD)]
    assert g.score(m, looking_at_wall)[0] < 0.05 * g.score(empty, looking_at_wall)[0]
    # a camera beside the wall looking sideways sees unknown space; looking back, the known free space
    beside = look_at(ORIGIN + [0.25, 0.0, 0.0], ORIGIN + [0.25, 1.0, 0.0])
    back = look_at(ORIGIN + [0.45, 0.0, 0.0], ORIGIN + [-1.0, 0.0, 0.0])
    s = g.score(m, [Viewpoint(beside), Viewpoint(back)])
    assert s[0] > 10 * g.score(m, looking_at_wall)[0]
    assert s[1] < s[0]
    with pytest.raises(ValidationError, match=r"viewpoints\[0\]\.T_world_cam"):
        g.score(m, [Viewpoint(np.eye(4) * 2)])
    assert g.score(m, []).shape == (0,)


def fruit_target(distance=0.5):
    """A point target on the fruit wall, on the optical axis."""
    return Target(centroid=ORIGIN + [distance + RES / 2, 0.0, 0.0], extent=np.zeros(3))


def test_osamcep_is_entropy_times_visible_target_voxels():
    g = OSAMCEP(OSAMCEP.Config(hfov_deg=60, vfov_deg=45))
    target = fruit_target()
    for n in (1, 3):
        m = wall_map(n_frames=n)
        occ = m.occupied_points(label=int(SemanticClass.FRUIT))
        near = occ[np.linalg.norm(occ - target.centroid, axis=1) <= g.config.d_max]
        H = entropy(m.class_probs(near)).mean()
        score = g.score(m, [Viewpoint(FORWARD, kind="exploitation", target_id=0)], [target])[0]
        # every visible near voxel is a surface voxel seen head-on (one voxel per voxel face in view)
        assert score == pytest.approx(len(near) * H, rel=0.2)


def test_osamcep_rises_with_entropy():
    g = OSAMCEP(OSAMCEP.Config())
    vp = [Viewpoint(FORWARD, kind="exploitation", target_id=0)]
    scores = [g.score(wall_map(n_frames=n), vp, [fruit_target()])[0] for n in (1, 2, 4, 8)]
    assert all(a > b for a, b in zip(scores, scores[1:]))
    h = [
        entropy(categorical(np.array([-np.log(3) - 0.1 * n, -np.log(3) + n, -np.log(3) - 0.1 * n])))
        for n in (1, 8)
    ]
    assert scores[0] / scores[-1] == pytest.approx(h[0] / h[1], rel=0.15)


def test_osamcep_falls_behind_an_occluder():
    g = OSAMCEP(OSAMCEP.Config())
    vp = [Viewpoint(FORWARD, kind="exploitation", target_id=0)]
    clear = wall_map()
    occluded = wall_map()
    # a leaf plate 0.3 m ahead, facing the camera, observed from the side (which does not see the fruit)
    y, z = np.meshgrid(np.linspace(-0.15, 0.15, 61), np.linspace(-0.15, 0.15, 61))
    plate = ORIGIN + np.stack([np.full(y.size, 0.3), y.ravel(), z.ravel()], axis=1)
    occluded.integrate_points(plate, ORIGIN + [0.1, -0.5, 0.0], np.full(len(plate), int(SemanticClass.LEAF)))
    s_clear = g.score(clear, vp, [fruit_target()])[0]
    s_occluded = g.score(occluded, vp, [fruit_target()])[0]
    assert s_clear > 0 and s_occluded < 0.1 * s_clear
    # with free voxels counted as partly occupied (p_occ 0.475 after one pass) visibility drops too
    g_opaque = OSAMCEP(OSAMCEP.Config(free_transparent=False))
    assert g_opaque.score(clear, vp, [fruit_target()])[0] < 0.1 * s_clear


def test_osamcep_checks_targets_and_ignores_targets_behind_the_camera():
    m = wall_map()
    g = OSAMCEP(OSAMCEP.Config())
    with pytest.raises(ValidationError, match=r"viewpoints\[0\]\.target_id"):
        g.score(m, [Viewpoint(FORWARD, target_id=3)], [fruit_target()])
    with pytest.raises(ValidationError, match=r"viewpoints\[0\]\.target_id"):
        g.score(m, [Viewpoint(FORWARD, target_id=None)], [fruit_target()])
    behind = Target(centroid=ORIGIN - [1.0, 0.0, 0.0])
    assert g.score(m, [Viewpoint(FORWARD, target_id=0)], [behind])[0] == 0.0


@pytest.fixture(scope="module")
def row_map():
    K = CameraIntrinsics.from_fov(160, 120, 60.0)
    scene = plant_row(0)
    m = SemanticVoxelMap(SemanticVoxelConfig(resolution=RES))
    for i, T in enumerate(row_poses(4, seed=1)):
        m.integrate(scene.render(K, T, i))
    fruit = m.occupied_points(label=int(SemanticClass.FRUIT))
    near = fruit[np.linalg.norm(fruit - fruit[len(fruit) // 2], axis=1) < 0.06]
    return m, Target(centroid=near.mean(axis=0), extent=np.ptp(near, axis=0))


def sphere_candidates(centre, n=20, radius=0.4):
    golden = np.pi * (3.0 - np.sqrt(5.0))
    out = []
    for i in range(n):
        z = 0.8 * (1.0 - 2.0 * (i + 0.5) / n)
        d = np.array(
            [np.sqrt(1 - z * z) * np.cos(golden * i), -abs(np.sqrt(1 - z * z) * np.sin(golden * i)) - 0.2, z]
        )
        out.append(Viewpoint(look_at(centre + radius * d / np.linalg.norm(d), centre), target_id=0))
    return out


@pytest.mark.parametrize("gain", [UVC, OSAMCEP])
def test_default_ray_grids_rank_candidates_like_dense_ones(row_map, gain):
    m, target = row_map
    vps = sphere_candidates(target.centroid)
    dense = gain(gain.Config(rays_per_voxel=6.0, max_rays=300)).score(m, vps, [target])
    default = gain(gain.Config()).score(m, vps, [target])
    assert np.ptp(dense) > 0
    assert spearmanr(default, dense).statistic >= 0.95
