"""The rasterised visibility pass against Open3D's ray cast (the reference backend): the same
triangle, depth and barycentrics per pixel on greenhouse rows of both crops; only pixels on an
object's edge may differ."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics
from octosplat.sim import meshing as M
from octosplat.sim import raster, render
from octosplat.sim.meshing import Mesh, ObjectGroup
from octosplat.sim.preview import preview_poses
from octosplat.sim.render import Renderer
from octosplat.sim.scenes import GreenhouseScene
from octosplat.sim.world import World


@pytest.fixture(scope="module", autouse=True)
def _kernel() -> None:
    if raster.kernel() is None:
        pytest.skip(f"rasterisation kernel unavailable: {raster.kernel_error()}")


@pytest.fixture(scope="module")
def dense_pepper_row() -> GreenhouseScene:
    """Greenhouse row 3 (tall dense bell pepper), without neighbouring rows."""
    return GreenhouseScene.create(row=3, replica=2, seed=1, neighbour_rows=False)


def _both(renderer: Renderer, cam: CameraIntrinsics, T: np.ndarray) -> tuple[tuple, tuple]:
    _, ref = renderer.cast(cam, T, backend="raycast")
    _, ras = renderer.cast(cam, T, backend="raster")
    return ref, ras


def _edges(instances: np.ndarray) -> np.ndarray:
    """[H, W] bool: pixels with a different instance (or a miss) among their 8 neighbours."""
    pad = np.pad(instances, 1, mode="edge")
    H, W = instances.shape
    edge = np.zeros((H, W), bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            edge |= pad[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W] != instances
    return edge


def _assert_agree(renderer: Renderer, cam: CameraIntrinsics, T: np.ndarray) -> None:
    (t0, p0, n0, uv0), (t1, p1, n1, uv1) = _both(renderer, cam, T)
    assert t1.dtype == np.float32 and p1.dtype == np.int32 and n1.shape == n0.shape and uv1.shape == uv0.shape
    tri_inst = renderer.mesh.tri_instance
    i0 = np.where(p0 >= 0, tri_inst[np.maximum(p0, 0)], -1)
    i1 = np.where(p1 >= 0, tri_inst[np.maximum(p1, 0)], -1)
    assert (p0 >= 0).mean() > 0.3  # the view sees the row
    assert np.mean(p0 == p1) >= 0.995
    assert np.mean(i0 == i1) >= 0.995
    both = (p0 >= 0) & (p1 >= 0)
    assert np.mean(np.abs(t0[both] - t1[both]) <= 1e-3) >= 0.995
    assert np.all(np.isinf(t1[p1 < 0])) and np.all(np.isfinite(t1[p1 >= 0]))
    # where they differ, it is on an object's edge
    H, W = cam.height, cam.width
    differ = (i0 != i1).reshape(H, W)
    assert not np.any(differ & ~_edges(i0.reshape(H, W)))
    # the same triangle: the same hit (Open3D's float barycentrics are the looser of the two)
    same = (p0 == p1) & (p0 >= 0)
    assert np.all(np.abs(t0[same] - t1[same]) <= 1e-3 * t0[same])
    assert np.percentile(np.abs(uv0[same] - uv1[same]), 99.9) < 1e-3
    assert np.abs(n0[same] - n1[same]).max() < 1e-3
    assert np.all(uv1 >= 0) and np.all(uv1.sum(axis=1) <= 1 + 1e-6)  # inside the triangle


@pytest.mark.parametrize("crop", ["pepper_row", "dense_pepper_row", "tomato_row"])
def test_raster_agrees_with_the_ray_cast_on_greenhouse_rows(crop, request, small_camera) -> None:
    scene = request.getfixturevalue(crop)
    poses = preview_poses(scene, 7) + scene.novel_view_poses(2, seed=3)
    for T in poses[1::2]:  # the overview, three waypoint views, a novel view
        _assert_agree(scene.renderer, small_camera, T)


def test_rendered_frames_agree(pepper_row) -> None:
    cam = CameraIntrinsics.from_fov(200, 150, 69.4)
    T = preview_poses(pepper_row, 3)[2]
    r = pepper_row.renderer
    a = r.render(cam, T, backend="raycast")
    b = r.render(cam, T, backend="raster")
    assert np.mean(a.instances == b.instances) >= 0.995 and np.mean(a.labels == b.labels) >= 0.995
    hit = (a.depth > 0) & (b.depth > 0)
    assert np.mean(np.abs(a.depth[hit] - b.depth[hit]) <= 1e-3) >= 0.995
    same = a.instances == b.instances
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(axis=2)
    # The ground's 2 mm grain cells have a face on its plane z = 0: which of the two a hit falls in
    # is decided by float rounding in either backend, so compare the ground by its mean colour.
    rays, _ = r.cast(cam, T)
    z = (rays[:, 2] + a.depth.ravel() * rays[:, 5]).reshape(a.depth.shape)
    ground = hit & (np.abs(z) < 1e-5)
    assert 0.1 < ground.mean() < 0.9
    assert np.mean(diff[same & ~ground] > 2) < 5e-3  # grain cells on a cell boundary may flip
    assert np.abs(a.rgb[same & ground].mean(axis=0) - b.rgb[same & ground].mean(axis=0)).max() < 1.5


def _grid_wall(n: int = 41) -> Renderer:
    """A 2 x 2 m wall of (n - 1)^2 x 2 triangles at z = 1 facing -z (towards a camera at the origin)."""
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    v = np.stack([x.ravel(), y.ravel(), np.ones(n * n)], 1)
    w = World(seed=0)
    tris = M.grid_triangles(n, n)
    w.add_fixture(ObjectGroup("wall", Mesh(v, tris), np.array([len(tris)]), np.float32([[0.5, 0.5, 0.5]])))
    return Renderer(w.build(), backend="raster")


def test_a_tessellated_wall_has_no_cracks_from_either_side() -> None:
    r = _grid_wall()
    cam = CameraIntrinsics(160, 120, 100.0, 105.0, 81.3, 57.9)  # off-centre principal point
    back = look_at([0.05, 0.02, 1.9], [0.0, 0.0, 1.0], up=[0.0, 1.0, 0.0])
    for T in (np.eye(4), back):  # from the front, and from behind (two-sided)
        t, p, _, uv = r.cast(cam, T)[1]
        assert np.all(p >= 0)  # every pixel sees the wall: no ray slips between two triangles
        ref_t, ref_p, _, _ = r.cast(cam, T, backend="raycast")[1]
        assert np.allclose(t, ref_t, rtol=1e-5) and np.mean(p == ref_p) > 0.99


def test_a_triangle_through_the_camera_plane_is_drawn_in_front_only() -> None:
    # ground plane z = 0 of two huge triangles, camera 0.2 m above looking along +x and down 10 deg
    w = World(seed=0)
    v = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    w.add_fixture(ObjectGroup("ground", Mesh(v, tris), np.array([2]), np.float32([[0.4, 0.3, 0.2]])))
    r = Renderer(w.build())
    cam = CameraIntrinsics.from_fov(120, 90, 80.0)
    eye = np.array([0.0, 0.0, 0.2])
    T = look_at(eye, eye + [1.0, 0.0, -np.tan(np.deg2rad(10.0))])
    (t0, p0, _, _), (t1, p1, _, _) = _both(r, cam, T)
    assert 0.3 < (p1 >= 0).mean() < 1.0  # ground below the horizon, sky above
    assert np.mean((p0 >= 0) == (p1 >= 0)) > 0.99
    hit = (p0 >= 0) & (p1 >= 0)
    assert np.allclose(t0[hit], t1[hit], rtol=1e-4)


def test_moved_vertices_are_drawn_where_they_are_now(tomato_row, small_camera) -> None:
    r = tomato_row.renderer
    T = preview_poses(tomato_row, 2)[1]
    rest = r.mesh.vertices
    try:
        r.set_vertices(rest + np.float32([0.0, 0.0, 0.05]))  # everything 5 cm up
        _assert_agree(r, small_camera, T)
        moved = r.render(small_camera, T).depth
    finally:
        r.set_vertices(rest)
    assert np.mean(np.abs(moved - r.render(small_camera, T).depth) > 1e-3) > 0.05


def test_threads_do_not_change_the_result(pepper_row, small_camera) -> None:
    T = preview_poses(pepper_row, 2)[1]
    one = raster.Rasterizer(pepper_row.mesh.vertices, pepper_row.mesh.triangles, threads=1)
    two = raster.Rasterizer(pepper_row.mesh.vertices, pepper_row.mesh.triangles, threads=2)
    for a, b in zip(one.cast(small_camera, T), two.cast(small_camera, T)):
        assert np.array_equal(a, b)


def test_a_view_of_nothing_misses_everywhere(pepper_row, small_camera) -> None:
    T = look_at([0.0, -1.0, 0.5], [0.0, -1.0, 5.0], up=[1.0, 0.0, 0.0])  # straight up at the sky
    t, p, n, uv = pepper_row.renderer.cast(small_camera, T, backend="raster")[1]
    assert np.all(p == -1) and np.all(np.isinf(t)) and not n.any() and not uv.any()


def test_backend_is_validated_naming_the_field(pepper_row, small_camera) -> None:
    with pytest.raises(ValidationError, match="backend"):
        pepper_row.renderer.render(small_camera, np.eye(4), backend="opengl")
    with pytest.raises(ValidationError, match="backend"):
        Renderer(pepper_row.mesh, backend="zbuffer")


def test_raster_falls_back_to_the_ray_cast_without_its_kernel(monkeypatch) -> None:
    r = _grid_wall(5)
    monkeypatch.setattr(raster, "kernel", lambda: None)
    cam = CameraIntrinsics.from_fov(32, 24, 60.0)
    t, p, _, _ = r.cast(cam, np.eye(4))[1]
    ref_t, ref_p, _, _ = r.cast(cam, np.eye(4), backend="raycast")[1]
    assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t)
    assert render.DEFAULT_BACKEND in render.BACKENDS


def test_the_scene_config_picks_the_backend() -> None:
    assert GreenhouseScene.Config().renderer == render.DEFAULT_BACKEND == "raster"
    with pytest.raises(pydantic.ValidationError, match="renderer"):
        GreenhouseScene.Config(renderer="opengl")
    scene = GreenhouseScene.create(row=5, replica=1, neighbour_rows=False, renderer="raycast")
    assert scene.renderer.backend == "raycast"
