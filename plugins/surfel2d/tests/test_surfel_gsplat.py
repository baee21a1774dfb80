"""The gsplat (CUDA) surfel backend: its conventions against the reference and its images and
gradients against the CPU kernel.

The agreement tests need a CUDA device and gsplat (they run in ``scripts/gpu_check.sh``). The
convention tests need only gsplat: they compare gsplat's own PyTorch projection of 2D Gaussians
with the reference's, so a change of convention on either side shows on a CPU machine too.
"""

from __future__ import annotations

import math

import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.sim.meshing import axis_angle
from octosplat.splat.rasterizer.testing import (
    camera_to_world,
    frustum_points,
    pinhole_K,
    uniform,
    viewmat_looking_at,
)
from octosplat_surfel2d.initialization import rotmat_to_quat
from octosplat_surfel2d.rasterizer import available_backends, cpu, rasterize_surfels, reference
from octosplat_surfel2d.rasterizer.gsplat_backend import distortion_from_moments, gsplat_colors
from octosplat_surfel2d.rasterizer.inputs import validate_inputs

PARAMS = ("means", "quats", "scales", "opacities", "features")


def _axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """[N, 3, 3] float64 rotations about ``axis`` [N, 3] by ``angle`` [N] (the simulator's Rodrigues)."""
    return torch.from_numpy(axis_angle(axis.numpy(), angle.numpy()))


def _turn_z_to(direction: torch.Tensor) -> torch.Tensor:
    """[N, 3, 3] the smallest rotations that take the z axis to the unit ``direction`` [N, 3]."""
    z = torch.tensor([0.0, 0.0, 1.0], dtype=direction.dtype).expand_as(direction)
    axis = torch.linalg.cross(z, direction, dim=-1)
    sin = axis.norm(dim=-1)
    x_axis = torch.tensor([1.0, 0.0, 0.0], dtype=direction.dtype)
    axis = torch.where(sin[:, None] > 1e-12, axis / sin.clamp(min=1e-12)[:, None], x_axis)
    return _axis_angle(axis, torch.atan2(sin, direction[:, 2]))


def facing_surfels(
    n: int, d: int, width: int, height: int, *, max_tilt_deg: float, seed: int, facing: str = "ray"
) -> dict:
    """Surfels 3-5 px wide (sigma) on screen, opacity <= 0.5, all in front of the near
    plane, each disk tilted at most ``max_tilt_deg`` from facing the camera: from the ray to its
    centre (``facing="ray"``) or from the camera's axis (``"axis"``).

    These are the conditions under which gsplat's image formation and the reference's coincide
    for colour, silhouette and normals (see ``gsplat_backend``): the low-pass filter never
    answers, no alpha reaches either clamp, and every pair above the alpha threshold (within
    3.1 sigma at this opacity) lies inside gsplat's 3.33-sigma screen box, which under perspective
    is only approximately the disk's (the margin covers it for small disks seen at up to ~50 degrees).
    With ``facing="axis"`` and no tilt, the ray hits and the centres have the same camera z, so
    depth and distortion coincide too.
    """
    g = torch.Generator().manual_seed(seed)
    K = pinhole_K(width, height, focal=0.9 * width)
    viewmat = viewmat_looking_at((0.2, -1.0, 0.6), (0.0, 0.0, 0.3))
    depth_range = (0.6, 1.4)
    p_cam = frustum_points(g, n, K, width, height, depth_range, 1.1)
    z_axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3)
    if facing == "ray":
        base = _turn_z_to(p_cam / p_cam.norm(dim=-1, keepdim=True))
    else:
        base = torch.eye(3, dtype=torch.float64).expand(n, 3, 3)
    phi = uniform(g, 0.0, 2 * math.pi, n)
    spin = _axis_angle(z_axis, uniform(g, 0, 2 * math.pi, n))
    tilt_axis = torch.stack([torch.cos(phi), torch.sin(phi), torch.zeros(n, dtype=torch.float64)], -1)
    tilt = _axis_angle(tilt_axis, uniform(g, 0.0, math.radians(max_tilt_deg), n))
    R_wc = viewmat[:3, :3].T
    focal = float(K[0, 0])
    # sigma 3-5 px on screen: wide enough that the filter never answers, small enough against the
    # depth that perspective barely bends the projected disk
    scales = uniform(g, 3.0, 5.0, n, 2) * p_cam[:, 2:3] / focal
    return {
        "means": camera_to_world(p_cam, viewmat),
        "quats": rotmat_to_quat(R_wc @ base @ tilt @ spin),
        "scales": scales,
        "opacities": uniform(g, 0.1, 0.5, n),
        "features": torch.rand(n, d, generator=g, dtype=torch.float64),
        "viewmat": viewmat,
        "K": K,
        "width": width,
        "height": height,
    }


def _float32(scene: dict) -> dict:
    return {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}


# -- without CUDA ------------------------------------------------------------------------------


def test_gsplat_backend_refuses_cpu_tensors_and_is_not_offered_without_cuda():
    scene = _float32(facing_surfels(10, 3, 32, 24, max_tilt_deg=30, seed=0))
    with pytest.raises(ValidationError, match="backend"):
        rasterize_surfels(**scene, backend="gsplat")
    if not torch.cuda.is_available():
        assert "gsplat" not in available_backends()
    assert available_backends()[-1] == "reference"


def test_distortion_from_depth_moments_is_the_pairwise_sum():
    g = torch.Generator().manual_seed(3)
    w = torch.rand(5, 7, 4, generator=g, dtype=torch.float64) * 0.25
    z = torch.rand(5, 7, 4, generator=g, dtype=torch.float64) * 2 + 0.3
    pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    pairwise = sum(w[..., i] * w[..., j] * (z[..., i] - z[..., j]) ** 2 for i, j in pairs)
    got = distortion_from_moments(w.sum(-1), (w * z).sum(-1), (w * z * z).sum(-1))
    torch.testing.assert_close(got, pairwise, atol=1e-12, rtol=1e-9)


def test_gsplat_colours_carry_centre_depth_and_its_square_with_gradients():
    scene = facing_surfels(12, 2, 32, 24, max_tilt_deg=30, seed=1)
    means = scene["means"].clone().requires_grad_(True)
    inp = validate_inputs(
        means, scene["quats"], scene["scales"], scene["opacities"], scene["features"], scene["viewmat"],
        scene["K"], 32, 24, 0.05, 100.0, "auto",
    )  # fmt: skip
    colors, z = gsplat_colors(inp)
    proj = reference.project(inp)
    assert colors.shape == (12, 4) and colors.dtype == torch.float32
    assert torch.equal(gsplat_colors(inp, squared=False)[0], colors[:, :3])
    torch.testing.assert_close(z, proj.depths)
    torch.testing.assert_close(colors[:, 2], z.float())
    torch.testing.assert_close(colors[:, 3], (z * z).float())
    colors[:, 2].sum().backward()
    torch.testing.assert_close(means.grad, scene["viewmat"][2, :3].expand(12, 3))


def test_the_backend_needs_gsplats_2dgs_entry_point():
    pytest.importorskip("gsplat")
    from octosplat.splat.rasterizer.gsplat_backend import gsplat_module
    from octosplat_surfel2d.rasterizer import gsplat_backend

    assert gsplat_module(gsplat_backend.ENTRY) is not None and gsplat_backend.gsplat_available()
    assert gsplat_module("no_such_rasterizer") is None


def test_gsplat_projection_conventions_match_the_reference():
    """gsplat's PyTorch projection of 2D Gaussians (the specification of its CUDA kernel) gives the
    reference's ray transforms, camera-facing normals and centre depths; for disks facing the
    camera along its axis its 2D means (the centre of the projected ellipse) are the projected
    centres the reference's low-pass filter uses."""
    pytest.importorskip("gsplat")
    from gsplat.cuda._torch_impl_2dgs import _fully_fused_projection_2dgs

    for tilt, facing in ((60.0, "ray"), (0.0, "axis")):
        check_means2d = facing == "axis"
        s = facing_surfels(40, 3, 64, 48, max_tilt_deg=tilt, seed=4, facing=facing)
        inp = validate_inputs(
            s["means"], s["quats"], s["scales"], s["opacities"], s["features"], s["viewmat"], s["K"],
            64, 48, 0.05, 100.0, "auto",
        )  # fmt: skip
        ours = reference.project(inp)
        scales3 = torch.cat([s["scales"], torch.ones_like(s["scales"][:, :1])], dim=1)
        radii, means2d, depths, M, normals = _fully_fused_projection_2dgs(
            s["means"], s["quats"], scales3, s["viewmat"][None], s["K"][None], 64, 48, 0.05, 100.0
        )
        torch.testing.assert_close(M[0], ours.transmats, atol=1e-9, rtol=1e-9)
        torch.testing.assert_close(normals[0], ours.normals, atol=1e-9, rtol=1e-9)
        torch.testing.assert_close(depths[0], ours.depths)
        assert bool((radii[0] > 0).all(dim=-1).all())
        if check_means2d:
            torch.testing.assert_close(means2d[0], ours.means2d, atol=1e-7, rtol=1e-7)
        else:  # tilted disks: the ellipse's centre moves off the projected centre
            assert float((means2d[0] - ours.means2d).abs().max()) > 1e-4


# -- on CUDA -----------------------------------------------------------------------------------


def _needs_gsplat() -> None:
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    if "gsplat" not in available_backends():
        pytest.skip("gsplat is not installed")
    if not cpu.kernel_available():
        pytest.skip("the CPU surfel kernel did not build")


def _render(scene: dict, device: str, backend: str, images: tuple[str, ...], seed: int = 0) -> tuple:
    """Render on ``device`` and backpropagate a random weighted sum of ``images``."""
    moved = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}
    leaves = {k: moved[k].clone().requires_grad_(True) for k in PARAMS}
    out = rasterize_surfels(**{**moved, **leaves}, backend=backend)
    g = torch.Generator().manual_seed(seed)
    loss = sum(
        (img * torch.rand(img.shape, generator=g).to(device)).sum()
        for img in (getattr(out, n) for n in images)
    )
    loss.backward()
    return out, {k: p.grad.cpu() for k, p in leaves.items()}


def _assert_grads_close(got: dict, want: dict, names: tuple[str, ...], rtol: float = 5e-3) -> None:
    for k in names:
        assert torch.isfinite(got[k]).all(), k
        scale = float(want[k].abs().max()) + 1e-12
        err = float((got[k] - want[k]).abs().max()) / scale
        assert err < rtol, f"grad {k}: max error {err:.2e} of max |grad| {scale:.2e}"


@pytest.mark.cuda
def test_gsplat_matches_cpu_kernel_on_tilted_surfels():
    """Colour, silhouette and camera-frame normals, and their gradients for every parameter."""
    _needs_gsplat()
    scene = _float32(facing_surfels(600, 6, 128, 96, max_tilt_deg=50, seed=21))
    images = ("features", "alpha", "normals")
    gpu, ggpu = _render(scene, "cuda", "gsplat", images)
    ref, gref = _render(scene, "cpu", "cpu", images)
    assert gpu.meta["backend"] == "gsplat" and ref.meta["backend"] == "cpu"
    assert float(ref.alpha.max()) > 0.5 and float((ref.alpha > 0.9).float().mean()) > 0.05
    torch.testing.assert_close(gpu.features.detach().cpu(), ref.features.detach(), atol=2e-4, rtol=0)
    torch.testing.assert_close(gpu.alpha.detach().cpu(), ref.alpha.detach(), atol=2e-4, rtol=0)
    torch.testing.assert_close(gpu.normals.detach().cpu(), ref.normals.detach(), atol=5e-4, rtol=0)
    assert gpu.meta["num_visible"] == ref.meta["num_visible"]
    _assert_grads_close(ggpu, gref, PARAMS)


@pytest.mark.cuda
def test_gsplat_matches_cpu_kernel_on_depth_and_distortion_of_facing_surfels():
    """Disks facing the camera: centre depth = hit depth, so depth and distortion agree too (their
    gradients for every parameter but the rotation, whose tilt moves only the reference's hits)."""
    _needs_gsplat()
    scene = _float32(facing_surfels(600, 3, 128, 96, max_tilt_deg=0, seed=22, facing="axis"))
    images = ("features", "depth", "alpha", "distortion")
    gpu, ggpu = _render(scene, "cuda", "gsplat", images, seed=1)
    ref, gref = _render(scene, "cpu", "cpu", images, seed=1)
    torch.testing.assert_close(gpu.depth.detach().cpu(), ref.depth.detach(), atol=5e-4, rtol=0)
    scale = float(ref.distortion.detach().abs().max())
    assert scale > 1e-4
    torch.testing.assert_close(
        gpu.distortion.detach().cpu(), ref.distortion.detach(), atol=2e-3 * scale, rtol=0
    )
    _assert_grads_close(ggpu, gref, ("means", "scales", "opacities", "features"))


@pytest.mark.cuda
def test_surfel_backbone_maps_on_cuda_through_gsplat():
    """The backbone on a CUDA device renders through gsplat by default and maps toy frames
    without a non-finite value; the map it makes renders alike through gsplat and through the CPU
    kernel (its surfels are small and tilted, so within the stated convention differences)."""
    _needs_gsplat()
    from octosplat.core.interfaces import BuildContext
    from octosplat.plugins import get_registry
    from octosplat.splat.toy_scene import toy_frames

    cls = get_registry().get("backbone", "surfel2d")
    backbone = cls(cls.Config(iterations=10), BuildContext(seed=0, device="cuda"))
    frames = toy_frames(3, 96, 72, seed=0)
    for f in frames:
        backbone.add_frame(f)
        backbone.optimize(10)
    s = backbone.store
    assert len(s) > 0 and s["means"].is_cuda
    for name in ("means", "quats", "log_scales", "logit_opacities", "colors", "semantics"):
        assert torch.isfinite(s[name]).all(), name
    f = frames[-1]
    out = backbone.render(f.intrinsics, f.T_world_cam)
    assert out.alpha.max() > 0.5
    k = f.intrinsics
    args = [s["means"], s["quats"], torch.exp(s["log_scales"]), torch.sigmoid(s["logit_opacities"]),
            torch.cat([s["colors"], s["semantics"]], dim=1)]  # fmt: skip
    viewmat = torch.as_tensor(torch.linalg.inv(torch.as_tensor(f.T_world_cam)), dtype=torch.float32)
    K = torch.as_tensor(k.K, dtype=torch.float32)
    with torch.no_grad():
        gpu = rasterize_surfels(*args, viewmat.cuda(), K.cuda(), k.width, k.height, backend="auto")
        ref = rasterize_surfels(*(a.cpu() for a in args), viewmat, K, k.width, k.height, backend="cpu")
    assert gpu.meta["backend"] == "gsplat"
    assert float((gpu.features.cpu() - ref.features).abs().mean()) < 1e-2
    assert float((gpu.alpha.cpu() - ref.alpha).abs().mean()) < 1e-2
