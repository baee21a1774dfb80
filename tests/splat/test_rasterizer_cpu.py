"""The compiled CPU rasterizer against the pure-PyTorch reference: values, gradients, edge cases."""

from __future__ import annotations

import pytest
import torch

from octosplat.splat.rasterizer import cpu, rasterize
from octosplat.splat.rasterizer.testing import plant_row_scene, random_scene, render_with_grads

PARAMS = ("means", "scales", "quats", "opacities", "features")
IMAGES = ("features", "depth", "alpha")


def test_kernel_builds():
    try:
        cpu.kernel()
    except RuntimeError as e:  # pragma: no cover - shows the compiler output
        pytest.fail(str(e))


@pytest.fixture(scope="module", autouse=True)
def _kernel():
    if not cpu.kernel_available():
        pytest.skip("CPU kernel did not build (see test_kernel_builds)")


def _render(scene: dict, backend: str, seed: int = 0, **kw):
    """Render with grads enabled; returns (output, {name: grad}) for a weighted-sum loss."""
    return render_with_grads(rasterize, scene, PARAMS, IMAGES, backend, seed, **kw)


def _assert_match(scene: dict, atol: float = 3e-5, grad_rtol: float = 2e-4, **kw) -> tuple:
    ref, gref = _render(scene, "reference", **kw)
    fast, gfast = _render(scene, "cpu", **kw)
    assert fast.meta["backend"] == "cpu" and fast.features.dtype == scene["means"].dtype
    assert fast.features.shape == ref.features.shape
    torch.testing.assert_close(fast.features, ref.features, atol=atol, rtol=0)
    torch.testing.assert_close(fast.depth, ref.depth, atol=atol * 10, rtol=0)
    torch.testing.assert_close(fast.alpha, ref.alpha, atol=atol, rtol=0)
    assert torch.equal(fast.meta["radii"] > 0, ref.meta["radii"] > 0)
    assert bool(((fast.meta["radii"] - ref.meta["radii"]).abs() <= 1).all())
    for k, g in gref.items():
        assert torch.isfinite(gfast[k]).all(), k
        if g.numel() == 0:
            continue
        scale = float(g.abs().max()) + 1e-12
        err = float((gfast[k] - g).abs().max()) / scale
        assert err < grad_rtol, f"grad {k}: max error {err:.2e} of max |grad| {scale:.2e}"
    return ref, fast


@pytest.mark.parametrize("anisotropic", [False, True])
@pytest.mark.parametrize("d", [0, 1, 3, 6, 32])
def test_matches_reference(anisotropic, d):
    scene = random_scene(250, d, 40, 30, anisotropic=anisotropic, seed=d + 10 * anisotropic)
    _assert_match(scene)


def test_partly_outside_behind_camera_and_near_plane():
    scene = random_scene(400, 4, 36, 28, seed=7, spread=2.0, depth_range=(-0.5, 2.0))
    ref, fast = _assert_match(scene, near=0.3)
    z = ref.meta["depths"]
    assert bool(((z < 0.3) & (fast.meta["radii"] == 0)).any())  # behind / too near: culled
    assert 0 < fast.meta["num_visible"] < 400


def test_far_plane_culls():
    scene = random_scene(100, 3, 24, 20, seed=8)
    ref, fast = _assert_match(scene, far=1.2)
    assert bool(((ref.meta["depths"] > 1.2) & (fast.meta["radii"] == 0)).any())


def test_early_termination_and_alpha_clamp():
    # Dense opaque layers: most pixels saturate (T <= 1e-4) and many pairs hit the 0.99 clamp.
    scene = random_scene(
        600, 3, 24, 18, seed=9, spread=1.0, scale_range=(0.04, 0.1), opacity_range=(0.9, 1.0)
    )
    ref, fast = _assert_match(scene)
    assert float((ref.alpha > 0.999).double().mean()) > 0.5


def test_large_gaussians_span_many_chunks_and_bands():
    scene = random_scene(30, 5, 64, 48, seed=12, scale_range=(0.05, 0.3), opacity_range=(0.2, 0.8))
    assert int(rasterize(**scene, backend="reference").meta["radii"].max()) > 16
    _assert_match(scene)


@pytest.mark.parametrize("band_height", [1, 3, 16, 64])
def test_band_height_does_not_change_the_image(band_height, monkeypatch):
    scene = random_scene(200, 3, 30, 50, seed=13, scale_range=(0.01, 0.15))
    base, gbase = _render(scene, "cpu")
    monkeypatch.setattr(cpu, "BAND_HEIGHT", band_height)
    out, grads = _render(scene, "cpu")
    assert torch.equal(out.features, base.features) and torch.equal(out.alpha, base.alpha)
    for k, g in gbase.items():
        torch.testing.assert_close(grads[k], g, atol=1e-5 * float(g.abs().max()), rtol=1e-5)


def test_deterministic_and_independent_of_thread_count():
    # large enough for every loop of the kernel to run in parallel
    scene = plant_row_scene(40000, 160, 120, d=4, seed=14)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one, gone = _render(scene, "cpu")
        torch.set_num_threads(max(2, threads))
        many, gmany = _render(scene, "cpu")
        again, gagain = _render(scene, "cpu")
    finally:
        torch.set_num_threads(threads)
    for a, b in ((one, many), (many, again)):
        assert torch.equal(a.features, b.features) and torch.equal(a.depth, b.depth)
    for k in gone:
        assert torch.equal(gone[k], gmany[k]) and torch.equal(gmany[k], gagain[k]), k


def test_plant_row_workload_matches_reference():
    scene = plant_row_scene(1500, 64, 48, dtype=torch.float64)
    _assert_match(scene, atol=5e-5, grad_rtol=5e-4)


def test_empty_and_all_culled():
    for n, z in ((0, 1.0), (20, -1.0)):
        scene = random_scene(max(n, 1), 3, 16, 12, seed=1)
        scene = {k: (v[:n].clone() if k in PARAMS and v is not None else v) for k, v in scene.items()}
        if n:
            scene["means"] = scene["means"] * 0 + torch.tensor([0.0, 0.0, z], dtype=torch.float64)
            scene["viewmat"] = torch.eye(4, dtype=torch.float64)
        out, grads = _render(scene, "cpu")
        assert out.features.shape == (12, 16, 3) and out.meta["num_visible"] == 0
        for img in (out.features, out.depth, out.alpha):
            assert float(img.detach().abs().sum()) == 0.0
        for g in grads.values():
            assert g.shape[0] == n and float(g.abs().sum()) == 0.0


def test_non_finite_parameters_are_culled_and_gradients_stay_finite():
    scene = random_scene(80, 3, 24, 20, seed=15)
    scene["means"][0, 1] = float("inf")
    scene["scales"][1, 0] = float("nan")
    scene["quats"][2] = 0.0
    scene["opacities"][3] = float("nan")
    scene["features"][4, 1] = float("-inf")
    out, grads = _render(scene, "cpu")
    assert out.meta["num_invalid"] == 5 and out.meta["radii"][:5].tolist() == [0, 0, 0, 0, 0]
    for img in (out.features, out.depth, out.alpha):
        assert torch.isfinite(img).all()
    for k, g in grads.items():
        assert torch.isfinite(g).all(), k
        assert float(g[:5].abs().sum()) == 0.0, k


def test_identity_quaternions_equal_no_quaternions():
    scene = random_scene(120, 3, 32, 24, anisotropic=True, seed=16)
    ident = {
        **scene,
        "quats": torch.tensor([[2.0, 0.0, 0.0, 0.0]], dtype=torch.float64).expand(120, 4).clone(),
    }
    a, ga = _render(ident, "cpu")
    b, gb = _render({**scene, "quats": None}, "cpu")
    torch.testing.assert_close(a.features, b.features, atol=1e-6, rtol=0)
    for k in ("means", "scales", "opacities", "features"):
        torch.testing.assert_close(ga[k], gb[k], atol=1e-5 * float(gb[k].abs().max()), rtol=1e-4)


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_isotropic_scales_render_as_their_expansion_bit_for_bit(backend):
    # [N, 1] scales (one per Gaussian) against the same values expanded to [N, 3]: the images
    # and every gradient are identical, the scale's gradient being the sum of the three axes'.
    scene = random_scene(400, 4, 40, 30, anisotropic=False, seed=19, dtype=torch.float32, spread=1.6)
    runs = []
    for isotropic in (False, True):
        sigma = scene["scales"][:, :1].clone().requires_grad_(True)
        scales = sigma if isotropic else sigma.expand(-1, 3)
        view, grads = render_with_grads(
            rasterize, {**scene, "scales": scales}, ("means", "opacities", "features"), IMAGES, backend
        )
        runs.append((view, {**grads, "scales": sigma.grad}))
    (a, ga), (b, gb) = runs
    for name in IMAGES:
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert float(ga["scales"].abs().sum()) > 0.0
    for name in ga:
        assert torch.equal(ga[name], gb[name]), name


def test_means2d_gradient_for_densification():
    scene = random_scene(150, 3, 32, 24, seed=17)
    grads = {}
    for backend in ("reference", "cpu"):
        out = rasterize(**scene | {"means": scene["means"].clone().requires_grad_(True)}, backend=backend)
        out.meta["means2d"].retain_grad()
        (out.features.sum() + out.alpha.sum()).backward()
        grads[backend] = out.meta["means2d"].grad
    ref = grads["reference"].float()
    torch.testing.assert_close(grads["cpu"], ref, atol=2e-4 * float(ref.abs().max()), rtol=0)


def test_auto_picks_the_compiled_kernel_on_cpu_tensors():
    scene = random_scene(10, 3, 16, 12, seed=18, dtype=torch.float32)
    out = rasterize(**scene)
    assert out.meta["backend"] == "cpu" and out.features.dtype == torch.float32
