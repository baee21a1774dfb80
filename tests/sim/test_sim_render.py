"""The camera, with either visibility pass (raster, raycast): z-depth, pixel-centre convention,
labels, shading kernel against reference."""

from __future__ import annotations

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, SemanticClass
from octosplat.sim import meshing as M
from octosplat.sim import render
from octosplat.sim.meshing import Mesh, ObjectGroup
from octosplat.sim.render import Renderer
from octosplat.sim.world import World


def _plane_and_ball(backend: str = render.DEFAULT_BACKEND) -> Renderer:
    """A 4 x 4 m wall at y = 2 (background) and a fruit ball of radius 0.1 m at the origin."""
    w = World(seed=0)
    v = np.array([[-2, 2, -2], [2, 2, -2], [2, 2, 2], [-2, 2, 2]], float)
    w.add_fixture(
        ObjectGroup(
            "wall",
            Mesh(v, np.array([[0, 1, 2], [0, 2, 3]])),
            np.array([2]),
            np.float32([[0.8, 0.8, 0.8]]),
            grain=0.2,
        )
    )
    t = M.sphere_template(48, 24)
    ball = M.deformed_ellipsoids(t, np.zeros((1, 3)), np.eye(3)[None], np.full((1, 3), 0.1))
    w.add_fixture(
        ObjectGroup(
            "fruit", ball, np.array([len(t.triangles)]), np.float32([[0.7, 0.1, 0.1]]), gloss=0.5, smooth=True
        )
    )
    mesh = w.build()
    mesh.instance_class[1] = int(SemanticClass.FRUIT)  # fixtures default to background
    return Renderer(mesh, backend=backend)


@pytest.fixture(scope="module", params=render.BACKENDS)
def renderer(request) -> Renderer:
    return _plane_and_ball(request.param)


def test_depth_is_z_along_the_optical_axis(renderer) -> None:
    cam = CameraIntrinsics.from_fov(160, 120, 70.0)
    T = look_at([0.0, -1.0, 0.0], [0.0, 2.0, 0.0])  # looking along +y, wall 3 m ahead
    res = renderer.render(cam, T)
    wall = res.instances == 0
    assert wall.mean() > 0.8
    assert np.allclose(res.depth[wall], 3.0, atol=1e-4)  # z-depth, not ray length, on a fronto-parallel wall
    ball = res.labels == int(SemanticClass.FRUIT)
    assert ball.any() and np.all(res.depth[ball] < 1.0) and np.all(res.depth[ball] >= 0.9 - 1e-4)


def test_pixel_centres_follow_the_projection_convention(renderer) -> None:
    # principal point off-centre: the ball's centre must project to u = fx x / z + cx
    cam = CameraIntrinsics(200, 160, 180.0, 180.0, 80.0, 90.0)
    T = look_at([0.0, -1.0, 0.0], [0.0, 2.0, 0.0])
    res = renderer.render(cam, T)
    v, u = np.nonzero(res.labels == int(SemanticClass.FRUIT))
    assert abs((u + 0.5).mean() - 80.0) < 0.3 and abs((v + 0.5).mean() - 90.0) < 0.3
    # and its silhouette radius matches f * atan(r / d)
    radius = np.sqrt(len(u) / np.pi)
    assert abs(radius - 180.0 * np.tan(np.arcsin(0.1 / 1.0))) < 1.0


def test_kernel_matches_the_numpy_reference(renderer) -> None:
    if render._kernel() is None:
        pytest.skip(f"shading kernel unavailable: {render._KERNEL_ERROR[0]}")
    cam = CameraIntrinsics.from_fov(160, 120, 80.0)
    for T in (look_at([0.3, -0.6, 0.2], [0.0, 0.0, 0.0]), look_at([-0.2, -0.4, -0.3], [0.0, 0.0, 0.05])):
        rays, hits = renderer.cast(cam, T, native=True)
        ref_rays, _ = renderer.cast(cam, T, native=False)
        assert np.allclose(rays, ref_rays, rtol=1e-6, atol=1e-7)
        a = renderer.shade(rays, hits, native=True)
        b = renderer.shade(rays, hits, native=False)
        for x, y in zip(a[1:], b[1:]):  # depth, instances, labels
            assert np.array_equal(x, y)
        diff = np.abs(a[0].astype(int) - b[0].astype(int)).max(axis=1)
        assert np.mean(diff > 1) < 2e-3  # grain cells may flip where a hit lies on a cell boundary
        assert np.mean(diff[diff <= 1] > 0) < 1e-2  # elsewhere float rounding only


def test_nothing_hit_gives_sky_and_no_depth(renderer) -> None:
    cam = CameraIntrinsics.from_fov(64, 48, 60.0)
    res = renderer.render(cam, look_at([0.0, -1.0, 0.0], [0.0, -3.0, 0.0]))  # looking away
    assert (res.depth == 0).all() and (res.instances == -1).all() and (res.labels == 0).all()
    assert res.rgb[..., 2].mean() > res.rgb[..., 0].mean()  # bluish sky


def test_bad_camera_is_rejected_naming_the_field(renderer) -> None:
    with pytest.raises(ValidationError, match="T_world_cam"):
        renderer.render(CameraIntrinsics.from_fov(64, 48, 60.0), np.eye(3))
    with pytest.raises(ValidationError, match="intrinsics"):
        renderer.render((64, 48), np.eye(4))
    with pytest.raises(ValidationError, match="intrinsics.width"):
        CameraIntrinsics.from_fov(0, 48, 60.0)
