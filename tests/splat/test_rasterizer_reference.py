"""The pure-PyTorch reference rasterizer: closed forms, the compositing rules, gradients, edge cases."""

from __future__ import annotations

import math

import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.splat.rasterizer import RasterOutput, available_backends, rasterize, reference
from octosplat.splat.rasterizer import constants as C
from octosplat.splat.rasterizer.inputs import validate_inputs
from octosplat.splat.rasterizer.testing import pinhole_K, random_scene


def _single(opacity: float = 0.6, s: float = 0.01, z: float = 1.0, dtype=torch.float64) -> dict:
    return {
        "means": torch.tensor([[0.0, 0.0, z]], dtype=dtype),
        "scales": torch.full((1, 3), s, dtype=dtype),
        "quats": None,
        "opacities": torch.tensor([opacity], dtype=dtype),
        "features": torch.tensor([[0.25, 0.5, 1.0]], dtype=dtype),
        "viewmat": torch.eye(4, dtype=dtype),
        "K": torch.tensor([[200.0, 0, 16], [0, 200.0, 12], [0, 0, 1]], dtype=dtype),
        "width": 32,
        "height": 24,
    }


def _brute_force(scene: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-pixel loops that follow the compositing rules literally (the oracle)."""
    inp = validate_inputs(**scene, near=0.01, far=100.0, backend="reference")
    proj = reference.project(inp)
    order = [i for i in torch.argsort(proj.depths, stable=True).tolist() if bool(proj.visible[i])]
    h, w, d = inp.height, inp.width, inp.num_channels
    feats = torch.zeros(h, w, d, dtype=torch.float64)
    depth = torch.zeros(h, w, dtype=torch.float64)
    alpha_img = torch.zeros(h, w, dtype=torch.float64)
    for y in range(h):
        for x in range(w):
            T = 1.0
            for i in order:
                dx = float(proj.means2d[i, 0]) - (x + 0.5)
                dy = float(proj.means2d[i, 1]) - (y + 0.5)
                a, b, c = (float(v) for v in proj.conics[i])
                sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                alpha = min(C.MAX_ALPHA, float(inp.opacities[i]) * math.exp(-sigma))
                if sigma < 0 or alpha < C.ALPHA_THRESHOLD:
                    continue
                if T * (1 - alpha) <= C.TRANSMITTANCE_MIN:
                    break
                feats[y, x] += alpha * T * inp.features[i].double()
                depth[y, x] += alpha * T * float(proj.depths[i])
                alpha_img[y, x] += alpha * T
                T *= 1 - alpha
    return feats, depth, alpha_img


def test_single_gaussian_matches_closed_form():
    sc = _single(opacity=0.6, s=0.01, z=1.0)
    out = rasterize(**sc, backend="reference")
    assert isinstance(out, RasterOutput) and out.meta["backend"] == "reference"
    assert out.features.shape == (24, 32, 3) and out.depth.shape == (24, 32) and out.alpha.shape == (24, 32)
    var = (200.0 * 0.01 / 1.0) ** 2 + C.EPS2D  # px^2, isotropic
    ys, xs = torch.meshgrid(
        torch.arange(24, dtype=torch.float64), torch.arange(32, dtype=torch.float64), indexing="ij"
    )
    d2 = (xs + 0.5 - 16.0) ** 2 + (ys + 0.5 - 12.0) ** 2
    expected = 0.6 * torch.exp(-0.5 * d2 / var)
    expected = torch.where(expected >= C.ALPHA_THRESHOLD, expected, torch.zeros_like(expected))
    torch.testing.assert_close(out.alpha, expected, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out.depth, expected * 1.0, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out.features[..., 2], expected, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out.features[..., 0], 0.25 * expected, rtol=1e-12, atol=1e-12)
    # the box holds every pixel that reaches 1/255, with gsplat's opacity-aware extent
    extent = math.sqrt(2 * math.log(0.6 * 255))
    assert int(out.meta["radii"][0]) == math.ceil(extent * math.sqrt(var))


def test_anisotropic_projection_closed_form():
    # A Gaussian elongated along world x, rotated 90 degrees about z -> elongated along image y.
    sc = _single(opacity=0.5, s=0.01, z=2.0)
    sc["scales"] = torch.tensor([[0.03, 0.01, 0.01]], dtype=torch.float64)
    half = math.sqrt(0.5)
    sc["quats"] = torch.tensor([[half, 0.0, 0.0, half]], dtype=torch.float64) * 3.0  # unnormalised
    inp = validate_inputs(**sc, near=0.01, far=100.0, backend="reference")
    proj = reference.project(inp)
    var_x = (200.0 * 0.01 / 2.0) ** 2 + C.EPS2D
    var_y = (200.0 * 0.03 / 2.0) ** 2 + C.EPS2D
    torch.testing.assert_close(proj.conics[0], torch.tensor([1 / var_x, 0.0, 1 / var_y], dtype=torch.float64))
    torch.testing.assert_close(proj.means2d[0], torch.tensor([16.0, 12.0], dtype=torch.float64))


@pytest.mark.parametrize("anisotropic", [False, True])
def test_reference_equals_brute_force_rules(anisotropic):
    sc = random_scene(40, 3, 12, 10, anisotropic=anisotropic, seed=3, opacity_range=(0.3, 0.99))
    sc["opacities"][:5] = 0.999  # exercise the 0.99 clamp
    out = rasterize(**sc, backend="reference")
    feats, depth, alpha = _brute_force(sc)
    torch.testing.assert_close(out.features, feats, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(out.depth, depth, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(out.alpha, alpha, rtol=1e-10, atol=1e-10)


def test_early_termination_stops_before_the_saturating_pair():
    # Ten co-centred opaque Gaussians: 0.99 each, T after k pairs is 0.01^k; the third pair
    # would bring T to 1e-6 <= 1e-4, so exactly two contribute at the centre pixel.
    n = 10
    sc = _single(opacity=0.999, s=0.05, z=1.0)
    sc["means"] = torch.tensor([[0.0, 0.0, 1.0 + 0.01 * i] for i in range(n)], dtype=torch.float64)
    sc["means"][:, :2] = torch.tensor([0.5 / 200.0, 0.5 / 200.0], dtype=torch.float64)  # on a pixel centre
    sc["scales"] = torch.full((n, 3), 0.05, dtype=torch.float64)
    sc["opacities"] = torch.full((n,), 0.999, dtype=torch.float64)
    sc["features"] = torch.arange(n, dtype=torch.float64)[:, None].expand(n, 3).clone()
    out = rasterize(**sc, backend="reference")
    a = out.alpha[12, 16].item()
    assert a == pytest.approx(0.99 + 0.99 * 0.01, abs=1e-12)
    assert out.features[12, 16, 0].item() == pytest.approx(0 * 0.99 + 1 * 0.99 * 0.01, abs=1e-12)


def test_gradcheck_float64_all_parameters():
    sc = random_scene(8, 2, 10, 8, anisotropic=True, seed=11, spread=1.1, scale_range=(0.03, 0.08))
    names = ["means", "scales", "quats", "opacities", "features"]
    params = [sc[k].clone().requires_grad_(True) for k in names]
    rest = {k: v for k, v in sc.items() if k not in names}
    weights = torch.rand(8, 10, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)

    def fn(*args):
        out = rasterize(**dict(zip(names, args)), **rest, backend="reference")
        img = torch.cat([out.features, out.depth[..., None], out.alpha[..., None]], dim=-1)
        return (img * weights).sum()

    assert torch.autograd.gradcheck(fn, params, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_empty_and_all_culled_return_zeros_and_backprop():
    for n, z in ((0, 1.0), (5, -1.0)):  # no Gaussians; all behind the camera
        sc = _single()
        sc["means"] = torch.zeros(n, 3, dtype=torch.float64) + torch.tensor(
            [0.0, 0.0, z], dtype=torch.float64
        )
        sc["scales"] = torch.full((n, 3), 0.01, dtype=torch.float64)
        sc["opacities"] = torch.full((n,), 0.5, dtype=torch.float64)
        sc["features"] = torch.ones(n, 3, dtype=torch.float64)
        for k in ("means", "scales", "opacities", "features"):
            sc[k].requires_grad_(True)
        out = rasterize(**sc, backend="reference")
        assert out.meta["num_visible"] == 0 and out.meta["radii"].shape == (n,)
        assert (
            float((out.features.abs().sum() + out.depth.abs().sum() + out.alpha.abs().sum()).detach()) == 0.0
        )
        (out.features.sum() + out.depth.sum() + out.alpha.sum()).backward()
        assert float(sc["means"].grad.abs().sum()) == 0.0


def test_culling_near_far_and_off_image():
    sc = _single()
    sc["means"] = torch.tensor(
        [[0.0, 0.0, 0.005], [0.0, 0.0, 150.0], [5.0, 0.0, 1.0], [0.0, 0.0, 1.0]], dtype=torch.float64
    )
    sc["scales"] = torch.full((4, 3), 0.01, dtype=torch.float64)
    sc["opacities"] = torch.full((4,), 0.5, dtype=torch.float64)
    sc["features"] = torch.ones(4, 3, dtype=torch.float64)
    out = rasterize(**sc, backend="reference")
    assert out.meta["radii"].tolist()[:3] == [0, 0, 0] and int(out.meta["radii"][3]) > 0
    assert out.meta["num_visible"] == 1


def test_non_finite_gaussians_are_culled_without_nan():
    sc = random_scene(30, 3, 16, 12, seed=5)
    sc["means"][0, 0] = float("nan")
    sc["scales"][1, 2] = float("inf")
    sc["quats"][2] = 0.0
    sc["opacities"][3] = float("nan")
    sc["features"][4, 0] = float("nan")
    params = {
        k: sc[k].clone().requires_grad_(True) for k in ("means", "scales", "quats", "opacities", "features")
    }
    out = rasterize(**{**sc, **params}, backend="reference")
    assert out.meta["num_invalid"] == 5 and out.meta["radii"][:5].tolist() == [0, 0, 0, 0, 0]
    loss = out.features.sum() + out.depth.sum() + out.alpha.sum()
    assert torch.isfinite(loss)
    loss.backward()
    for k, p in params.items():
        assert torch.isfinite(p.grad).all(), k


def test_float32_matches_float64():
    sc64 = random_scene(60, 4, 20, 14, seed=2)
    sc32 = {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in sc64.items()}
    o64, o32 = rasterize(**sc64, backend="reference"), rasterize(**sc32, backend="reference")
    assert o32.features.dtype == torch.float32
    torch.testing.assert_close(o32.features.double(), o64.features, atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(o32.alpha.double(), o64.alpha, atol=2e-5, rtol=1e-4)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"means": torch.zeros(3, 2)}, "means.shape"),
        ({"scales": torch.zeros(2, 3)}, "scales.shape"),
        ({"quats": torch.zeros(1, 3)}, "quats.shape"),
        ({"opacities": torch.zeros(1, 2)}, "opacities.shape"),
        ({"features": torch.zeros(3)}, "features.shape"),
        ({"features": torch.zeros(1, 3, dtype=torch.int64)}, "features.dtype"),
        ({"features": torch.zeros(1, 3, dtype=torch.float32)}, "features.dtype"),
        ({"viewmat": torch.eye(3)}, "viewmat.shape"),
        ({"viewmat": torch.full((4, 4), float("nan"))}, "viewmat"),
        ({"K": -pinhole_K(8, 8)}, "K"),
        ({"width": 0}, "width"),
        ({"height": 2.5}, "height"),
        ({"near": 0.0}, "near"),
        ({"far": 0.001}, "far"),
        ({"backend": "vulkan"}, "backend"),
    ],
)
def test_bad_input_is_rejected_with_the_field_name(change, field):
    sc = _single()
    sc.update(change)
    with pytest.raises(ValidationError) as err:
        rasterize(**sc)
    assert err.value.field == field


def test_isotropic_scales_may_be_given_as_one_column():
    sc = random_scene(20, 3, 16, 12, anisotropic=False, seed=4)
    full = rasterize(**sc, backend="reference")
    one = rasterize(**{**sc, "scales": sc["scales"][:, :1].clone()}, backend="reference")
    torch.testing.assert_close(one.features, full.features)


def test_available_backends_lists_reference_last():
    names = available_backends()
    assert names[-1] == "reference" and len(set(names)) == len(names)


def test_auto_falls_back_to_the_reference_with_one_warning(monkeypatch, caplog):
    import octosplat.splat.rasterizer as rast

    monkeypatch.setattr(rast.cpu, "kernel_available", lambda: False)
    monkeypatch.setattr(rast, "_WARNED", set())
    sc = random_scene(10, 3, 12, 10, seed=6)
    with caplog.at_level("WARNING", logger="octosplat.splat.rasterizer"):
        outs = [rasterize(**sc) for _ in range(3)]
    assert all(o.meta["backend"] == "reference" for o in outs)
    assert sum("reference" in r.getMessage() for r in caplog.records) == 1
    with pytest.raises(RuntimeError, match="could not be built"):
        rasterize(**sc, backend="cpu")
