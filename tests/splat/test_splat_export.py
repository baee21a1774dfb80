"""PLY export: the standard 3DGS layout, round trips, other readers, coloured point clouds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.splat.export import (
    SH_C0,
    read_gaussian_ply,
    read_ply,
    read_point_cloud_ply,
    write_gaussian_ply,
    write_point_cloud_ply,
)

STANDARD = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    + [f"f_rest_{i}" for i in range(45)]
    + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
)


def _gaussians(n: int = 50, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "means": rng.normal(size=(n, 3)).astype(np.float32),
        "log_scales": rng.uniform(-6, -3, (n, 1)).astype(np.float32),
        "logit_opacities": rng.normal(size=n).astype(np.float32),
        "colors": rng.uniform(0, 1, (n, 3)).astype(np.float32),
    }


def test_header_has_the_standard_3dgs_property_order(tmp_path) -> None:
    path = write_gaussian_ply(tmp_path / "g.ply", **_gaussians(), extras={"semantic": np.zeros((50, 3))})
    header = path.read_bytes().split(b"end_header")[0].decode()
    assert header.startswith("ply\nformat binary_little_endian 1.0\n")
    assert "element vertex 50" in header
    props = [line.split()[-1] for line in header.splitlines() if line.startswith("property")]
    assert props[: len(STANDARD)] == STANDARD
    assert props[len(STANDARD) :] == ["semantic_0", "semantic_1", "semantic_2"]
    assert all(line.split()[1] == "float" for line in header.splitlines() if line.startswith("property"))
    size = len(path.read_bytes()) - len(header) - len("end_header\n")
    assert size == 50 * 4 * (len(STANDARD) + 3)


def test_gaussian_round_trip_keeps_pre_activation_values(tmp_path) -> None:
    g = _gaussians()
    ply = read_gaussian_ply(write_gaussian_ply(tmp_path / "g.ply", **g, extras={"label": np.arange(50.0)}))
    assert np.array_equal(ply.means, g["means"])
    assert np.array_equal(ply.log_scales, np.repeat(g["log_scales"], 3, axis=1))
    assert np.array_equal(ply.opacity_logits, g["logit_opacities"])
    assert np.allclose(ply.colors, g["colors"], atol=1e-6)
    assert np.allclose(ply.f_dc, (g["colors"] - 0.5) / SH_C0, atol=1e-6)
    assert np.array_equal(ply.quats, np.tile([1, 0, 0, 0], (50, 1)).astype(np.float32))
    assert ply.f_rest.shape == (50, 45) and not ply.f_rest.any() and not ply.normals.any()
    assert np.allclose(ply.opacities, 1 / (1 + np.exp(-g["logit_opacities"])))
    assert np.array_equal(ply.extras["label"], np.arange(50.0, dtype=np.float32))


def test_surfel_scales_get_a_flat_third_axis_and_quaternions_pass_through(tmp_path) -> None:
    g = _gaussians(10)
    g["log_scales"] = np.full((10, 2), -4.0, np.float32)
    quats = np.random.default_rng(1).normal(size=(10, 4)).astype(np.float32)
    ply = read_gaussian_ply(write_gaussian_ply(tmp_path / "s.ply", **g, quats=quats))
    assert np.all(ply.log_scales[:, :2] == -4.0) and np.all(ply.log_scales[:, 2] < math.log(1e-6))
    assert np.array_equal(ply.quats, quats)


def test_plyfile_reads_what_we_write(tmp_path) -> None:
    plyfile = pytest.importorskip("plyfile")
    g = _gaussians()
    data = plyfile.PlyData.read(str(write_gaussian_ply(tmp_path / "g.ply", **g)))
    vertex = data["vertex"]
    assert [p.name for p in vertex.properties] == STANDARD
    assert np.array_equal(np.asarray(vertex["opacity"]), g["logit_opacities"])
    assert np.array_equal(np.asarray(vertex["scale_1"]), g["log_scales"][:, 0])


def test_reader_accepts_other_writers_layouts(tmp_path) -> None:
    plyfile = pytest.importorskip("plyfile")
    n = 4
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2"]
    names += ["rot_0", "rot_1", "rot_2", "rot_3"]  # gsplat-style: no normals, no f_rest
    table = np.zeros(n, dtype=[(k, ">f4") for k in names])
    table["x"] = np.arange(n)
    table["rot_0"] = 1.0
    for text in (False, True):
        path = tmp_path / f"other_{text}.ply"
        plyfile.PlyData([plyfile.PlyElement.describe(table, "vertex")], text=text, byte_order=">").write(
            str(path)
        )
        ply = read_gaussian_ply(path)
        assert np.array_equal(ply.means[:, 0], np.arange(n, dtype=np.float32))
        assert ply.normals.shape == (n, 3) and ply.f_rest.shape == (n, 0)


def test_point_cloud_round_trip_and_open3d_reads_it(tmp_path) -> None:
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(30, 3)).astype(np.float32)
    colors = rng.integers(0, 256, (30, 3)).astype(np.uint8)
    labels = rng.integers(0, 3, 30)
    path = write_point_cloud_ply(tmp_path / "fruit.ply", pts, colors, labels)
    p, c, lab = read_point_cloud_ply(path)
    assert np.array_equal(p, pts) and np.array_equal(c, colors) and np.array_equal(lab, labels)
    o3d = pytest.importorskip("open3d")
    cloud = o3d.io.read_point_cloud(str(path))
    assert np.allclose(np.asarray(cloud.points), pts, atol=1e-6)
    assert np.allclose(np.asarray(cloud.colors), colors / 255.0, atol=1e-6)
    p2, c2, lab2 = read_point_cloud_ply(write_point_cloud_ply(tmp_path / "f.ply", pts, colors / 255.0))
    assert np.array_equal(c2, colors) and lab2 is None
    assert read_point_cloud_ply(write_point_cloud_ply(tmp_path / "g.ply", pts))[1].max() == 128


def test_empty_clouds_are_valid_files(tmp_path) -> None:
    ply = read_gaussian_ply(
        write_gaussian_ply(
            tmp_path / "e.ply", np.zeros((0, 3)), np.zeros((0, 1)), np.zeros(0), np.zeros((0, 3))
        )
    )
    assert ply.means.shape == (0, 3)
    pts, _, _ = read_point_cloud_ply(write_point_cloud_ply(tmp_path / "e2.ply", np.zeros((0, 3))))
    assert pts.shape == (0, 3)


def test_bad_input_is_rejected_naming_the_argument(tmp_path) -> None:
    g = _gaussians(5)
    with pytest.raises(ValidationError, match="log_scales"):
        write_gaussian_ply(tmp_path / "b.ply", **{**g, "log_scales": np.zeros((5, 4))})
    with pytest.raises(ValidationError, match="means"):
        write_gaussian_ply(tmp_path / "b.ply", **{**g, "means": np.full((5, 3), np.nan)})
    with pytest.raises(ValidationError, match="colors"):
        write_point_cloud_ply(tmp_path / "b.ply", np.zeros((5, 3)), np.zeros((4, 3)))
    assert not (tmp_path / "b.ply").exists()
    (tmp_path / "junk.ply").write_bytes(b"not a ply")
    with pytest.raises(ValidationError, match="ply"):
        read_ply(tmp_path / "junk.ply")
    good = write_gaussian_ply(tmp_path / "t.ply", **g).read_bytes()
    (tmp_path / "cut.ply").write_bytes(good[:-10])
    with pytest.raises(ValidationError, match="truncated"):
        read_ply(tmp_path / "cut.ply")
