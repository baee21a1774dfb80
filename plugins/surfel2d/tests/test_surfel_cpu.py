"""The compiled CPU surfel kernel against the pure-PyTorch reference: values, gradients, edge cases."""

from __future__ import annotations

import pytest
import torch

import octosplat.splat.rasterizer.cpu as core_cpu
from octosplat.splat.rasterizer.testing import render_with_grads
from octosplat_surfel2d.rasterizer import cpu, rasterize_surfels
from octosplat_surfel2d.rasterizer.testing import plant_row_surfels, random_surfels

PARAMS = ("means", "quats", "scales", "opacities", "features")
IMAGES = ("features", "depth", "alpha", "normals", "distortion")


def test_kernel_builds():
    try:
        cpu.kernel()
    except RuntimeError as e:  # pragma: no cover - shows the compiler output
        pytest.fail(str(e))


@pytest.fixture(scope="module", autouse=True)
def _kernel():
    if not cpu.kernel_available():
        pytest.skip("CPU surfel kernel did not build (see test_kernel_builds)")


def _render(scene: dict, backend: str, seed: int = 0, **kw):
    """Render with grads enabled; returns (output, {name: grad}) for a random weighted-sum loss."""
    return render_with_grads(rasterize_surfels, scene, PARAMS, IMAGES, backend, seed, **kw)


def _assert_match(scene: dict, atol: float = 2e-5, grad_rtol: float = 1e-3, **kw) -> tuple:
    """Kernel (float32) vs reference (float64) on the same float32-representable inputs.

    ``atol`` allows for surfels seen at grazing angles: the hit's coordinates divide by the cosine
    between ray and disk, which amplifies float32 rounding (about 1e-5 at one degree).
    """
    scene = {k: (v.float().double() if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}
    ref, gref = _render(scene, "reference", **kw)
    fast, gfast = _render(scene, "cpu", **kw)
    assert fast.meta["backend"] == "cpu" and fast.features.dtype == scene["means"].dtype
    for name in IMAGES:
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.shape == b.shape, name
        torch.testing.assert_close(a.detach(), b.detach(), atol=atol, rtol=0, msg=name)
    assert fast.meta["num_visible"] == ref.meta["num_visible"]
    assert torch.equal(
        fast.meta["boxes"][:, 0] <= fast.meta["boxes"][:, 1],
        ref.meta["boxes"][:, 0] <= ref.meta["boxes"][:, 1],
    )
    for k, g in gref.items():
        assert torch.isfinite(gfast[k]).all(), k
        if g.numel() == 0:
            continue
        scale = float(g.abs().max()) + 1e-12
        err = float((gfast[k] - g).abs().max()) / scale
        assert err < grad_rtol, f"grad {k}: max error {err:.2e} of max |grad| {scale:.2e}"
    return ref, fast


@pytest.mark.parametrize("d", [0, 3, 16])
def test_matches_reference_on_random_scenes(d):
    scene = random_surfels(70, d, 32, 24, seed=d)
    ref, _ = _assert_match(scene)
    assert float(ref.alpha.detach().max()) > 0.5 and ref.meta["num_visible"] > 40


def test_partly_outside_behind_and_through_the_near_plane():
    scene = random_surfels(
        80, 2, 30, 22, seed=5, spread=2.0, depth_range=(-0.3, 1.0), scale_range=(0.02, 0.08)
    )
    ref, fast = _assert_match(scene, near=0.2)
    assert 0 < fast.meta["num_visible"] < 80


def test_large_saturating_surfels_and_the_alpha_clamp():
    scene = random_surfels(25, 3, 28, 20, seed=3, scale_range=(0.05, 0.3), opacity_range=(0.9, 0.999))
    ref, _ = _assert_match(scene)
    alpha = ref.alpha.detach()
    assert float(alpha.mean()) > 0.9 and float(alpha.max()) > 0.999  # pixels reach the termination


@pytest.mark.parametrize("band", [1, 8, 64])
def test_band_height_does_not_change_the_result(monkeypatch, band):
    monkeypatch.setattr(core_cpu, "BAND_HEIGHT", band)
    _assert_match(random_surfels(50, 2, 24, 20, seed=11))


def test_thread_count_does_not_change_the_result():
    scene = plant_row_surfels(40000, 64, 48, d=3, seed=2)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one, g1 = _render(scene, "cpu")
        torch.set_num_threads(2)
        two, g2 = _render(scene, "cpu")
    finally:
        torch.set_num_threads(before)
    for name in IMAGES:
        assert torch.equal(getattr(one, name), getattr(two, name)), name
    for k in PARAMS:
        assert torch.equal(g1[k], g2[k]), k


def test_empty_and_all_culled_render_zeros_and_backprop():
    empty = random_surfels(0, 3, 16, 12)
    out, grads = _render(empty, "cpu")
    assert out.features.shape == (12, 16, 3) and float(out.alpha.detach().abs().sum()) == 0.0
    assert all(g.shape[0] == 0 for g in grads.values())
    behind = random_surfels(10, 3, 16, 12, depth_range=(-2.0, -1.0))
    out, grads = _render(behind, "cpu")
    assert out.meta["num_visible"] == 0 and float(out.alpha.detach().abs().sum()) == 0.0
    assert all(float(g.abs().sum()) == 0.0 for g in grads.values())


def test_non_finite_surfels_are_culled_without_nan():
    scene = random_surfels(30, 2, 20, 16, seed=4)
    scene["means"][3, 0] = float("nan")
    scene["quats"][5] = 0.0
    scene["features"][7, 1] = float("inf")
    out, grads = _render(scene, "cpu")
    assert out.meta["num_invalid"] == 3
    assert all(bool(torch.isfinite(getattr(out, name)).all()) for name in IMAGES)
    assert all(bool(torch.isfinite(g).all()) for g in grads.values())
    assert float(grads["opacities"][[3, 5, 7]].abs().sum()) == 0.0
