"""The CPU kernel writes every element of its outputs: memory left over from earlier tensors
(here filled with NaN or with ones just before each call) never shows through, and culled
Gaussians get exact zeros."""

from __future__ import annotations

import pytest
import torch

from octosplat.splat.rasterizer import cpu
from octosplat.splat.rasterizer.testing import random_scene

W, H = 36, 28


@pytest.fixture(scope="module", autouse=True)
def _kernel():
    if not cpu.kernel_available():
        pytest.skip("CPU kernel did not build (see tests/splat/test_rasterizer_cpu.py)")


def _poison(value: float, *shapes: tuple[int, ...]) -> None:
    """Allocate and free tensors of ``shapes`` filled with ``value``, so that the next
    allocations of those sizes are likely to get that memory back uninitialised."""
    junk = [torch.full(s, value) for s in shapes]
    del junk


def _scene(anisotropic: bool) -> dict:
    """Gaussians in view, partly outside, behind the camera, beyond far, faint and non-finite."""
    s = random_scene(400, 6, W, H, anisotropic=anisotropic, seed=21, spread=2.0, depth_range=(-0.5, 2.0))
    s = {k: (cpu.as_f32(v) if isinstance(v, torch.Tensor) else v) for k, v in s.items()}
    s["means"][0, 1] = float("nan")
    s["opacities"][1] = 1e-4  # below the alpha threshold
    s["means"][2] = torch.tensor([0.0, 0.0, 50.0])  # beyond far
    s["scales"] = s["scales"] if anisotropic else s["scales"][:, :1].contiguous()
    return s


def _run(s: dict, value: float) -> dict[str, torch.Tensor]:
    """Projection and compositing forward and backward, each after poisoning memory with
    ``value``; returns every output by name."""
    k, n, d = cpu.kernel(), s["means"].shape[0], s["features"].shape[1]
    q = s["quats"] if s["quats"] is not None else torch.empty(0)
    consts = cpu.KERNEL_CONSTANTS
    _poison(value, (n, 2), (n, 3), (n,), (n, 2), (n,))
    proj = k.project_forward(
        s["means"], s["scales"], q, s["opacities"], s["viewmat"], s["K"], W, H, 0.3, 10.0, consts, True
    )
    m2, con, dep, rad, inv = proj
    bh = cpu.band_height(H)
    _poison(value, (H, W, d), (H, W), (H, W), (H, W), (H, W))
    comp = k.composite_forward(m2, con, dep, s["opacities"], s["features"], rad, W, H, bh, consts)
    feats, depth, alpha, final_T, last_rank, *bins = comp
    g = torch.Generator().manual_seed(3)
    v_feats, v_depth, v_alpha = (torch.randn(t.shape, generator=g) for t in (feats, depth, alpha))
    _poison(value, (n, 2), (n, 3), (n,), (n,), (n, d))
    cgrads = k.composite_backward(
        *bins, feats, depth, final_T, last_rank, v_feats, v_depth, v_alpha, n, W, H, bh, consts
    )
    v_m2, v_con, v_dep = (torch.randn(*shape, generator=g) for shape in ((n, 2), (n, 3), (n,)))
    _poison(value, (n, 3), tuple(s["scales"].shape), (n, 4))
    pgrads = k.project_backward(
        s["means"], s["scales"], q, s["viewmat"], s["K"], W, H, rad, con, v_m2, v_con, v_dep, consts
    )
    names = ["means2d", "conics", "depths", "radii", "invalid", "features", "depth", "alpha"]
    out = dict(zip(names, [*proj, *comp[:3]]))
    out.update(zip(["v_means2d", "v_conics", "v_depths", "v_opacities", "v_features"], cgrads))
    out.update(zip(["v_means", "v_scales", "v_quats"], pgrads))
    return {key: t for key, t in out.items() if t is not None}


@pytest.mark.parametrize("anisotropic", [False, True])
def test_outputs_do_not_depend_on_leftover_memory(anisotropic: bool) -> None:
    s = _scene(anisotropic)
    a, b = _run(s, float("nan")), _run(s, 1.0)
    for name, t in a.items():
        assert torch.equal(t.view(torch.uint8), b[name].view(torch.uint8)), name  # bit for bit
        if t.is_floating_point():
            assert torch.isfinite(t).all(), name
    culled = a["radii"][:, 0] == 0
    assert 0 < int(culled.sum()) < culled.numel()
    assert a["invalid"][0] and int(a["invalid"].sum()) == 1
    assert float(a["depths"][0]) == 0.0  # a non-finite Gaussian has no depth
    assert float(a["means2d"][0].abs().sum()) == 0.0 and float(a["conics"][0].abs().sum()) == 0.0
    assert bool(culled[:3].all())
    grads = ("v_means2d", "v_conics", "v_depths", "v_opacities", "v_features", "v_means", "v_scales")
    for name in grads + (("v_quats",) if anisotropic else ()):
        assert float(a[name][culled].abs().sum()) == 0.0, name
        assert float(a[name][~culled].abs().sum()) > 0.0, name
