"""gsplat (CUDA) against the CPU kernel on the same inputs; runs where CUDA and gsplat are present."""

from __future__ import annotations

import pytest
import torch

from octosplat.splat.rasterizer import available_backends, rasterize
from octosplat.splat.rasterizer.testing import plant_row_scene, random_scene

pytestmark = pytest.mark.cuda

PARAMS = ("means", "scales", "quats", "opacities", "features")


def _needs_gsplat() -> None:
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    if "gsplat" not in available_backends():
        pytest.skip("gsplat is not installed")


def _render(scene: dict, device: str, backend: str) -> tuple:
    moved = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}
    params = {k: moved[k].clone().requires_grad_(True) for k in PARAMS if moved.get(k) is not None}
    out = rasterize(**{**moved, **params}, backend=backend)
    g = torch.Generator().manual_seed(0)
    weights = [torch.rand(img.shape, generator=g).to(device) for img in (out.features, out.depth, out.alpha)]
    loss = sum((img * w).sum() for img, w in zip((out.features, out.depth, out.alpha), weights))
    loss.backward()
    return out, {k: p.grad.cpu() for k, p in params.items()}


@pytest.mark.parametrize("anisotropic", [False, True])
def test_gsplat_matches_cpu_kernel(anisotropic):
    _needs_gsplat()
    # opacity below 0.99 so that the alpha clamp (0.99 here, 0.999 in gsplat) never acts
    scene = random_scene(
        2000, 6, 96, 72, anisotropic=anisotropic, seed=21, dtype=torch.float32, opacity_range=(0.05, 0.95)
    )
    cuda, gcuda = _render(scene, "cuda", "gsplat")
    cpu, gcpu = _render(scene, "cpu", "cpu")
    assert cuda.meta["backend"] == "gsplat" and cpu.meta["backend"] == "cpu"
    torch.testing.assert_close(cuda.features.cpu(), cpu.features, atol=2e-4, rtol=0)
    torch.testing.assert_close(cuda.depth.cpu(), cpu.depth, atol=5e-4, rtol=0)
    torch.testing.assert_close(cuda.alpha.cpu(), cpu.alpha, atol=2e-4, rtol=0)
    assert torch.equal(cuda.meta["radii"].cpu() > 0, cpu.meta["radii"] > 0)
    for k, g in gcpu.items():
        scale = float(g.abs().max()) + 1e-12
        err = float((gcuda[k] - g).abs().max()) / scale
        assert err < 2e-3, f"grad {k}: max error {err:.2e} of max |grad| {scale:.2e}"


def test_gsplat_matches_cpu_on_the_mapping_workload():
    _needs_gsplat()
    scene = plant_row_scene(20000, 160, 120)
    cuda, _ = _render(scene, "cuda", "gsplat")
    cpu, _ = _render(scene, "cpu", "cpu")
    torch.testing.assert_close(cuda.features.cpu(), cpu.features, atol=5e-4, rtol=0)
    torch.testing.assert_close(cuda.alpha.cpu(), cpu.alpha, atol=5e-4, rtol=0)


def test_auto_picks_gsplat_for_cuda_tensors():
    _needs_gsplat()
    scene = random_scene(50, 3, 32, 24, seed=22, dtype=torch.float32)
    out = rasterize(**{k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in scene.items()})
    assert out.meta["backend"] == "gsplat" and out.features.is_cuda
