"""Mesh building blocks: closed fruit surfaces, their volume and centroid, surface sampling."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from octosplat.sim import meshing as M


def _ellipsoid(radii, centre=(0.0, 0.0, 0.0), R=None, grid=(48, 24), radial=None):
    t = M.sphere_template(*grid)
    R = np.eye(3) if R is None else R
    return t, M.deformed_ellipsoids(t, np.array([centre], float), R[None], np.array([radii], float), radial)


@pytest.mark.parametrize("radii", [(0.04, 0.04, 0.045), (0.03, 0.05, 0.02), (0.025, 0.025, 0.025)])
def test_volume_matches_analytic_ellipsoid(radii) -> None:
    R = M.axis_angle(np.array([[0.3, -0.5, 0.8]]), [0.7])[0]
    _, mesh = _ellipsoid(radii, centre=(1.2, -0.4, 0.9), R=R)
    analytic = 4.0 / 3.0 * np.pi * np.prod(radii)
    # an inscribed 48x24 polyhedron lies within 1 % below the smooth surface
    rel = M.closed_volume(mesh) / analytic - 1.0
    assert -0.01 < rel < 0.0


def test_volume_error_shrinks_quadratically_with_tessellation() -> None:
    radii = (0.04, 0.035, 0.05)
    analytic = 4.0 / 3.0 * np.pi * np.prod(radii)
    grids = [(12, 6), (24, 12), (48, 24), (96, 48)]
    errs = [abs(M.closed_volume(_ellipsoid(radii, grid=g)[1]) / analytic - 1) for g in grids]
    assert errs[0] > errs[1] > errs[2] > errs[3]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.0) & (ratios < 5.0))  # halving the edge length quarters the error
    assert errs[3] < 0.002


def test_fruit_mesh_is_closed_and_outward() -> None:
    t = M.sphere_template(24, 14)
    radial = 1.0 + 0.08 * np.cos(4 * t.phi) * np.sin(t.theta) ** 2
    _, mesh = _ellipsoid((0.04, 0.04, 0.045), radial=radial[None], grid=(24, 14))
    legacy = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.triangles)
    )
    assert legacy.is_watertight() and legacy.is_orientable()
    assert not legacy.is_self_intersecting()
    assert M.closed_volume(mesh) > 0  # outward winding gives a positive volume


def test_centroid_of_translated_ellipsoid() -> None:
    _, mesh = _ellipsoid((0.03, 0.04, 0.05), centre=(0.5, 1.5, -0.25))
    assert np.allclose(M.closed_centroid(mesh), [0.5, 1.5, -0.25], atol=1e-6)


def test_radial_factor_must_be_positive() -> None:
    t = M.sphere_template(8, 4)
    with pytest.raises(ValueError, match="positive"):
        M.deformed_ellipsoids(
            t, np.zeros((1, 3)), np.eye(3)[None], np.ones((1, 3)), -np.ones((1, len(t.theta)))
        )


def test_surface_samples_are_uniform_over_area() -> None:
    # two squares of area 1 and 3: samples split 1:3 and lie on the squares
    v = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [1, 1, 0],
            [0, 1, 0],
            [2, 0, 0],
            [2 + 3**0.5, 0, 0],
            [2 + 3**0.5, 3**0.5, 0],
            [2, 3**0.5, 0],
        ],
        float,
    )
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    pts = M.sample_surface(M.Mesh(v, tris), 40000, np.random.default_rng(0))
    share = float(np.mean(pts[:, 0] > 1.5))
    assert abs(share - 0.75) < 4 * np.sqrt(0.75 * 0.25 / 40000)
    assert np.allclose(pts[:, 2], 0.0)
    first = pts[pts[:, 0] < 1.5]
    assert first.min() >= 0.0 and first[:, :2].max() <= 1.0
    # inside one unit square the points are uniform: each quadrant holds a quarter
    q = np.mean((first[:, 0] < 0.5) & (first[:, 1] < 0.5))
    assert abs(q - 0.25) < 0.02


def test_tubes_and_blades_have_expected_topology() -> None:
    paths = np.stack([np.linspace([0, 0, 0], [0, 0, 1], 5), np.linspace([1, 0, 0], [1, 1, 0], 5)])
    tube = M.tubes(paths, np.full((2, 5), 0.01), sides=6)
    assert tube.vertices.shape == (2 * 5 * 6, 3) and tube.triangles.shape == (2 * 4 * 6 * 2, 3)
    radius = np.linalg.norm(tube.vertices[:30, :2], axis=1)
    assert np.allclose(radius, 0.01)
    frames = M.orthonormal_frame(np.array([[1.0, 0.0, 0.0]]))
    blade = M.leaf_blades(
        frames[:, :, [2, 1, 0]] * [1, 1, 1],
        np.zeros((1, 3)),
        np.array([0.1]),
        np.array([0.05]),
        np.zeros(1),
        np.zeros(1),
        np.zeros(1),
        7,
        5,
    )
    assert blade.triangles.shape == (6 * 4 * 2, 3)
    span = blade.vertices.max(axis=0) - blade.vertices.min(axis=0)
    assert np.isclose(np.sort(span)[-1], 0.1, atol=1e-6)  # flat blade: its length is the midrib
