"""Scene assembly for the viewer: covariances, orientations, colours, paths, labels, snapshots."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from octosplat.config import dump_config, load_config
from octosplat.core.errors import ConfigError, ValidationError
from octosplat.splat.export import read_gaussian_ply, write_gaussian_ply
from octosplat.view.run_folder import load_run, read_fruits_csv, timing_caption
from octosplat.view.scene import (
    CLASS_RGB,
    UNKNOWN_CLASS_RGB,
    camera_orientations,
    class_colors,
    fruit_label_text,
    gain_colors,
    gaussian_covariances,
    matrix_to_quat,
    polyline_segments,
    quat_to_matrix,
    subsample,
)
from octosplat.view.snapshot import camera_shape, gaussians_from_ply


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_covariance_is_diagonal_variance_without_rotation_and_rotates_with_the_quaternion():
    log_s = np.log([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]])
    half = math.sqrt(0.5)
    quats = np.array([[1.0, 0, 0, 0], [half, 0, 0, half]])  # identity, 90 degrees about z
    cov = gaussian_covariances(log_s, quats)
    assert cov.shape == (2, 3, 3) and cov.dtype == np.float32
    np.testing.assert_allclose(cov[0], np.diag([0.01, 0.04, 0.09]), atol=1e-7)
    np.testing.assert_allclose(cov[1], np.diag([0.04, 0.01, 0.09]), atol=1e-7)  # x and y swap


def test_covariances_are_symmetric_positive_for_random_gaussians():
    rng = np.random.default_rng(0)
    cov = gaussian_covariances(rng.normal(-4, 1, (50, 3)), rng.normal(size=(50, 4))).astype(np.float64)
    np.testing.assert_allclose(cov, np.transpose(cov, (0, 2, 1)), rtol=1e-5, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_quaternions_round_trip_through_matrices():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = quat_to_matrix(q)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (200, 1, 1)), atol=1e-12)
    back = matrix_to_quat(R)
    np.testing.assert_allclose(quat_to_matrix(back), R, atol=1e-12)
    assert np.all(back[:, 0] >= 0)


def test_camera_orientation_of_a_pose_gives_its_rotation_and_position():
    T = np.eye(4)
    T[:3, :3] = _rot_z(0.7)
    T[:3, 3] = [1.0, 2.0, 3.0]
    wxyz, pos = camera_orientations(T[None])
    np.testing.assert_allclose(wxyz[0], [math.cos(0.35), 0, 0, math.sin(0.35)], atol=1e-12)
    np.testing.assert_allclose(pos[0], [1, 2, 3])
    assert camera_orientations(np.zeros((0, 4, 4)))[0].shape == (0, 4)


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: gaussian_covariances(np.zeros((3, 2)), np.ones((3, 4))), "log_scales"),
        (lambda: gaussian_covariances(np.zeros((3, 3)), np.ones((2, 4))), "quats"),
        (lambda: quat_to_matrix(np.zeros((1, 4))), "quats"),
        (lambda: camera_orientations(np.eye(3)[None]), "T_world_cams"),
        (lambda: polyline_segments(np.zeros((4, 2))), "points"),
        (lambda: class_colors(np.array([0.5, 1.0])), "labels"),
        (lambda: subsample(10, 0), "limit"),
    ],
)
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ValidationError) as e:
        call()
    assert e.value.field == field


def test_class_colours_follow_the_class_table():
    rgb = class_colors(np.array([0, 1, 2, -1, 7]))
    assert rgb.dtype == np.uint8
    assert [tuple(int(v) for v in c) for c in rgb] == [
        CLASS_RGB[0],
        CLASS_RGB[1],
        CLASS_RGB[2],
        CLASS_RGB[-1],
        UNKNOWN_CLASS_RGB,
    ]


def test_gain_colours_run_from_the_lowest_to_the_highest_gain():
    rgb = gain_colors(np.array([0.2, 1.0, 0.6, np.nan])).astype(int)
    assert rgb[1, 0] > rgb[2, 0] > rgb[0, 0]  # red grows with the gain
    np.testing.assert_array_equal(rgb[3], rgb[0])  # a non-finite gain counts as the lowest
    np.testing.assert_array_equal(gain_colors(np.array([0.5, 0.5])), gain_colors(np.array([1.0, 1.0])))
    assert gain_colors(np.zeros(0)).shape == (0, 3)


def test_path_segments_join_consecutive_cameras():
    seg = polyline_segments(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]]))
    np.testing.assert_array_equal(seg, [[[0, 0, 0], [1, 0, 0]], [[1, 0, 0], [1, 1, 0]]])
    assert polyline_segments(np.zeros((1, 3))).shape == (0, 2, 3)


def test_fruit_label_gives_the_volume_in_cubic_centimetres():
    assert fruit_label_text(3, 1.524e-4) == "fruit 3: 152.4 cm³"


def test_subsample_keeps_everything_below_the_limit_and_a_sorted_subset_above():
    np.testing.assert_array_equal(subsample(5, 10), np.arange(5))
    idx = subsample(1000, 100)
    assert len(idx) == len(set(idx)) == 100 and np.all(np.diff(idx) > 0)


def test_camera_shape_is_the_vertical_field_of_view_and_aspect():
    from octosplat.core.types import CameraIntrinsics

    fov, aspect = camera_shape(CameraIntrinsics(160, 120, 100.0, 60.0, 80.0, 60.0))
    assert fov == pytest.approx(math.pi / 2) and aspect == pytest.approx(4 / 3)


def test_gaussian_layer_from_a_3dgs_ply(tmp_path):
    means = np.array([[0, 0, 0], [1, 2, 3.0]])
    path = write_gaussian_ply(
        tmp_path / "g.ply",
        means,
        np.log([[0.01], [0.02]]),
        np.array([0.0, 2.0]),
        np.array([[1.0, 0, 0], [0, 0.5, 1]]),
    )
    layer = gaussians_from_ply(read_gaussian_ply(path), np.array([1, 2]))
    np.testing.assert_allclose(layer.centers, means)
    np.testing.assert_allclose(layer.rgbs, [[1, 0, 0], [0, 0.5, 1]], atol=1e-6)
    np.testing.assert_allclose(layer.opacities[:, 0], [0.5, 1 / (1 + math.exp(-2))], atol=1e-6)
    np.testing.assert_allclose(layer.covariances[1], np.eye(3) * 4e-4, atol=1e-9)
    np.testing.assert_array_equal(layer.labels, [1, 2])
    unlabelled = gaussians_from_ply(read_gaussian_ply(path), np.array([1, 2, 3]))  # count mismatch
    np.testing.assert_array_equal(unlabelled.labels, [-1, -1])


def _minimal_run_folder(d):
    d.mkdir()
    root = Path(__file__).resolve().parents[2]
    cfg = load_config(root / "configs" / "smoke.yaml")
    (d / "config.yaml").write_text(yaml.safe_dump(dump_config(cfg), sort_keys=False))
    write_gaussian_ply(
        d / "gaussians.ply", np.zeros((3, 3)), np.full((3, 1), -4.0), np.zeros(3), np.full((3, 3), 0.5)
    )
    (d / "fruits.csv").write_text(
        "id,centroid_x,centroid_y,centroid_z,volume,num_points\n0,0.5,0.1,0.6,8e-05,300\n1,0.6,-0.1,0.7,4e-05,200\n"
    )
    (d / "timings.csv").write_text("viewpoint,total_s\n0,3.0\n1,1.0\n2,2.0\n")


def test_a_run_folder_without_checkpoint_shows_its_files_and_is_left_unchanged(tmp_path):
    d = tmp_path / "run"
    _minimal_run_folder(d)
    before = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    snap = load_run(d)
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir()} == before  # nothing written
    assert len(snap.gaussians) == 3 and np.all(snap.gaussians.labels == -1)
    np.testing.assert_array_equal(snap.fruits.ids, [0, 1])
    np.testing.assert_allclose(snap.fruits.volumes, [8e-5, 4e-5])
    assert snap.voxel_points.shape == (0, 3) and snap.camera_path.shape == (0, 3)
    assert "3 viewpoints, median 2.00 s/viewpoint" in snap.caption


def test_not_a_run_folder_and_a_bad_fruits_csv_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="not a run folder"):
        load_run(tmp_path)
    bad = tmp_path / "fruits.csv"
    bad.write_text("id,centroid_x,centroid_y,centroid_z,volume\n0,0.5,x,0.6,1e-5\n")
    with pytest.raises(ValidationError, match="fruits.csv"):
        read_fruits_csv(bad)
    assert timing_caption(tmp_path / "missing.csv") == ""
