"""Closed-form geometry of single surfels, for the reference and the CPU kernel alike."""

from __future__ import annotations

import math

import pytest
import torch

from octosplat_surfel2d.rasterizer import cpu, rasterize_surfels
from octosplat_surfel2d.rasterizer.constants import ALPHA_THRESHOLD

W, H, F = 64, 48, 100.0
K = torch.tensor([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
BACKENDS = [
    "reference",
    pytest.param(
        "cpu", marks=pytest.mark.skipif(not cpu.kernel_available(), reason="CPU surfel kernel did not build")
    ),
]


def _quat_axis_angle(axis: tuple[float, float, float], angle: float) -> torch.Tensor:
    a = torch.tensor(axis, dtype=torch.float64)
    a = a / a.norm()
    return torch.cat([torch.tensor([math.cos(angle / 2)], dtype=torch.float64), math.sin(angle / 2) * a])


def _quat_mul(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return torch.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])  # fmt: skip


def _disk(center, quat, scale: float, opacity: float, backend: str, **kw):
    return rasterize_surfels(
        means=torch.tensor([center], dtype=torch.float64),
        quats=quat[None].clone(),
        scales=torch.tensor([[scale, scale]], dtype=torch.float64),
        opacities=torch.tensor([opacity], dtype=torch.float64),
        features=torch.ones(1, 1, dtype=torch.float64),
        viewmat=torch.eye(4, dtype=torch.float64),
        K=K,
        width=W,
        height=H,
        backend=backend,
        **kw,
    )


def _pixel_grid():
    ys = torch.arange(H, dtype=torch.float64) + 0.5
    xs = torch.arange(W, dtype=torch.float64) + 0.5
    ys, xs = torch.meshgrid(ys, xs, indexing="ij")
    return xs, ys


def _rays():
    xs, ys = _pixel_grid()
    return torch.stack([(xs - K[0, 2]) / F, (ys - K[1, 2]) / F, torch.ones_like(xs)], dim=-1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_face_on_disk_is_a_gaussian_circle_of_the_expected_radius(backend):
    o, s, z = 0.9, 0.05, 1.0  # sigma = F s / z = 5 px
    out = _disk((0.0, 0.0, z), torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64), s, o, backend)
    xs, ys = _pixel_grid()
    r = torch.sqrt((xs - W / 2) ** 2 + (ys - H / 2) ** 2)
    sigma = F * s / z
    expected = o * torch.exp(-0.5 * (r / sigma) ** 2)
    expected = torch.where(expected >= ALPHA_THRESHOLD, expected, torch.zeros_like(expected))
    torch.testing.assert_close(out.alpha, expected, atol=2e-6, rtol=0)
    radius = sigma * math.sqrt(2 * math.log(o / ALPHA_THRESHOLD))  # where alpha reaches 1/255
    covered = out.alpha > 0
    assert bool(covered[r < radius - 0.05].all()) and not bool(covered[r > radius + 0.05].any())
    torch.testing.assert_close(
        out.expected_depth()[covered], torch.full_like(r[covered], z), atol=1e-5, rtol=0
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_edge_on_disk_leaves_only_the_filter_blob_and_near_edge_on_a_thin_line(backend):
    o, s, z = 0.9, 0.05, 1.0
    face = _disk((0.0, 0.0, z), torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64), s, o, backend)
    # Normal along camera x: the disk's plane x = 0 holds the camera centre and projects to the
    # line u = cx, which no pixel centre lies on.
    edge = _disk((0.0, 0.0, z), _quat_axis_angle((0, 1, 0), math.pi / 2), s, o, backend)
    assert float(edge.alpha.sum()) < 0.02 * float(face.alpha.sum())
    xs, ys = _pixel_grid()
    d = torch.sqrt((xs - W / 2) ** 2 + (ys - H / 2) ** 2)
    assert float(edge.alpha.max()) > 0.5 * o  # the low-pass filter keeps it visible at its centre
    assert not bool((edge.alpha[d > 2.5] > 0).any())  # ... and nowhere else
    # Tilted 3 degrees off edge-on: a line as long as the disk and a few pixels wide.
    tilt = _disk((0.0, 0.0, z), _quat_axis_angle((0, 1, 0), math.pi / 2 - math.radians(3)), s, o, backend)
    covered = tilt.alpha > 0
    radius = F * s / z * math.sqrt(2 * math.log(o / ALPHA_THRESHOLD))
    assert int(covered.any(dim=1).sum()) >= int(1.7 * radius)  # rows: about the diameter
    assert int(covered.any(dim=0).sum()) <= 4  # columns


@pytest.mark.parametrize("backend", BACKENDS)
def test_tilted_disk_depth_is_the_ray_plane_intersection_and_normals_face_the_camera(backend):
    centre = torch.tensor([0.02, -0.01, 0.8], dtype=torch.float64)
    q = _quat_mul(
        _quat_axis_angle((1, 0, 0), math.radians(40)), _quat_axis_angle((0, 1, 0), math.radians(20))
    )
    flipped = _quat_mul(q, torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64))  # normal reversed
    out = _disk(tuple(centre.tolist()), q, 0.06, 0.95, backend)
    out_flipped = _disk(tuple(centre.tolist()), flipped, 0.06, 0.95, backend)
    from octosplat.splat.rasterizer.reference import quat_to_rotmat

    n = quat_to_rotmat(q[None])[0, :, 2]
    n = -n if float(n @ centre) > 0 else n
    rays = _rays()
    plane_z = float(n @ centre) / (rays @ n)  # camera z of each pixel ray's hit on the plane
    strong = out.alpha > 0.3
    assert int(strong.sum()) > 50
    tol = 1e-9 if backend == "reference" else 2e-5
    torch.testing.assert_close(out.expected_depth()[strong], plane_z[strong], atol=tol, rtol=0)
    centre_px = (int(F * centre[0] / centre[2] + W / 2), int(F * centre[1] / centre[2] + H / 2))
    assert abs(float(out.expected_depth()[centre_px[1], centre_px[0]]) - 0.8) < 0.01
    # Normals: the camera-facing unit normal times alpha, whichever way the disk's own normal points.
    torch.testing.assert_close(out.normals, out.alpha[..., None] * n, atol=tol * 10, rtol=0)
    torch.testing.assert_close(out_flipped.normals, out.normals, atol=tol * 10, rtol=0)
    assert bool(((out.normals * rays).sum(-1)[out.alpha > 0] < 0).all())


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_stacked_disks_give_the_pairwise_distortion(backend):
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]] * 2, dtype=torch.float64)
    out = rasterize_surfels(
        means=torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 0.7]], dtype=torch.float64),
        quats=q,
        scales=torch.full((2, 2), 0.2, dtype=torch.float64),
        opacities=torch.tensor([0.6, 0.8], dtype=torch.float64),
        features=torch.zeros(2, 0, dtype=torch.float64),
        viewmat=torch.eye(4, dtype=torch.float64),
        K=K,
        width=W,
        height=H,
        backend=backend,
    )
    a1, a2 = out.alpha.new_tensor(0.6), out.alpha.new_tensor(0.8)
    xs, ys = _pixel_grid()
    r2 = (xs - W / 2) ** 2 + (ys - H / 2) ** 2
    g1 = torch.exp(-0.5 * r2 / (F * 0.2 / 0.5) ** 2)
    g2 = torch.exp(-0.5 * r2 / (F * 0.2 / 0.7) ** 2)
    w1, w2 = a1 * g1, a2 * g2 * (1 - a1 * g1)
    torch.testing.assert_close(out.distortion, w1 * w2 * 0.2**2, atol=2e-6, rtol=0)
    torch.testing.assert_close(out.depth, w1 * 0.5 + w2 * 0.7, atol=2e-6, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hits_nearer_than_the_near_plane_are_dropped(backend):
    # A disk seen obliquely from 0.3 m reaches nearer than 0.25 m on one side.
    q = _quat_axis_angle((0, 1, 0), math.radians(60))
    far = _disk((0.0, 0.0, 0.3), q, 0.05, 0.9, backend, near=0.05)
    cut = _disk((0.0, 0.0, 0.3), q, 0.05, 0.9, backend, near=0.25)
    z = far.expected_depth()
    keep = far.alpha > 0.05
    assert bool((z[keep] < 0.25).any()) and bool((z[keep] > 0.25).any())
    assert float(cut.alpha[keep & (z < 0.24)].max()) == 0.0
    torch.testing.assert_close(cut.alpha[keep & (z > 0.26)], far.alpha[keep & (z > 0.26)], atol=1e-6, rtol=0)
    behind = _disk((0.0, 0.0, 0.2), q, 0.05, 0.9, backend, near=0.25)  # centre nearer than near
    assert float(behind.alpha.max()) == 0.0 and behind.meta["num_visible"] == 0
