"""The CPU kernel's pre-culling (``cpu.PRE_CULL``) changes no image, radius or gradient, and no map."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from octosplat.plugins import get_registry
from octosplat.splat.rasterizer import cpu, rasterize
from octosplat.splat.rasterizer.testing import random_scene, render_with_grads
from octosplat.splat.toy_scene import toy_frames

PARAMS = ("means", "scales", "quats", "opacities", "features")
IMAGES = ("features", "depth", "alpha")


@pytest.fixture(scope="module", autouse=True)
def _kernel():
    if not cpu.kernel_available():
        pytest.skip("CPU kernel did not build (see test_rasterizer_cpu.py::test_kernel_builds)")


def _render(scene: dict, pre_cull: bool, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(cpu, "PRE_CULL", pre_cull)
    return render_with_grads(rasterize, scene, PARAMS, IMAGES, "cpu", seed=1)


def _outside_but_visible(out, width: int, height: int) -> int:
    """Gaussians that are drawn although their projected centre lies outside the image."""
    m = out.meta["means2d"].detach()
    outside = (m[:, 0] < 0) | (m[:, 0] > width) | (m[:, 1] < 0) | (m[:, 1] > height)
    return int((outside & (out.meta["radii"] > 0)).sum())


@pytest.mark.parametrize("anisotropic", [True, False])
def test_pre_culling_renders_and_differentiates_identically(anisotropic, monkeypatch) -> None:
    # Centres over three times the field of view, from behind the camera to well beyond it, and
    # Gaussians up to 40 px wide: many straddle the image border, most miss the image.
    scene = random_scene(
        3000,
        4,
        64,
        48,
        anisotropic=anisotropic,
        seed=5,
        dtype=torch.float32,
        depth_range=(-0.5, 3.0),
        spread=3.0,
        scale_range=(0.002, 0.15),
    )
    full, g_full = _render(scene, False, monkeypatch)
    culled, g_culled = _render(scene, True, monkeypatch)
    for name in IMAGES:
        assert torch.equal(getattr(full, name), getattr(culled, name)), name
    assert torch.equal(full.meta["radii"], culled.meta["radii"])
    assert torch.equal(full.meta["depths"], culled.meta["depths"])
    drawn = full.meta["radii"] > 0
    assert torch.equal(full.meta["means2d"][drawn], culled.meta["means2d"][drawn])
    for name in g_full:
        assert torch.equal(g_full[name], g_culled[name]), name
    # Not vacuous: most Gaussians in front of the camera are culled, some straddle the border.
    in_front = full.meta["depths"] > 0.01
    assert int((in_front & ~drawn).sum()) > 1000
    assert _outside_but_visible(full, 64, 48) > 20
    assert int((full.meta["depths"] < 0).sum()) > 200


def _edge_rows(backbone, width: int, height: int) -> dict[str, torch.Tensor]:
    """Gaussians for the first keyframe's camera: centres 1-6 px outside each image border (their
    boxes reach into the image), far outside it, behind the camera and inside the near plane."""
    camera = backbone.keyframes[0].camera
    k = camera.intrinsics
    u = np.array([-1.0, -3.0, -6.0, width + 1.0, width + 4.0, 10.0, 20.0, -40.0, width + 60.0, 16.0, 24.0])
    v = np.array([10.0, 20.0, 5.0, 12.0, 30.0, -2.0, height + 3.0, 10.0, 20.0, 18.0, 18.0])
    z = np.array([0.4, 0.5, 0.6, 0.45, 0.5, 0.5, 0.55, 0.5, 0.5, -0.3, 0.004])
    p_cam = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)
    T = camera.T_world_cam
    means = torch.from_numpy(p_cam @ T[:3, :3].T + T[:3, 3]).float()
    n = len(u)
    scale = torch.from_numpy(np.abs(z) * 2.5 / k.fx).float()  # a 2.5 px standard deviation
    g = torch.Generator().manual_seed(0)
    return {
        "means": means,
        "colors": torch.rand(n, 3, generator=g),
        "semantics": torch.rand(n, 3, generator=g),
        "logit_opacities": torch.full((n,), 2.0),
        "log_scales": torch.log(scale)[:, None],
        "birth_frame": torch.zeros(n, dtype=torch.int64),
        "source_label": torch.zeros(n, dtype=torch.int64),
    }


def _map(pre_cull: bool, monkeypatch: pytest.MonkeyPatch) -> dict[str, torch.Tensor]:
    monkeypatch.setattr(cpu, "PRE_CULL", pre_cull)
    cls = get_registry().get("backbone", "sgs")
    backbone = cls(cls.Config(downscale=1, mixins=[{"type": "robust_mapping"}], seed=0))
    frames = toy_frames(3, 48, 36, seed=2)
    backbone.add_frame(frames[0])
    backbone.store.add(_edge_rows(backbone, 48, 36))
    backbone.optimize(6)
    for frame in frames[1:]:
        backbone.add_frame(frame)
        backbone.optimize(6)
    return {name: backbone.store[name].detach().clone() for name in backbone.store}


def test_sgs_map_is_bit_identical_with_and_without_pre_culling(monkeypatch) -> None:
    full = _map(False, monkeypatch)
    culled = _map(True, monkeypatch)
    assert full.keys() == culled.keys()
    for name in full:
        assert torch.equal(full[name], culled[name]), name
