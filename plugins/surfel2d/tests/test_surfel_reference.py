"""The pure-PyTorch surfel reference: float64 gradcheck, culling, non-finite input, bad arguments."""

from __future__ import annotations

import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat_surfel2d.rasterizer import rasterize_surfels
from octosplat_surfel2d.rasterizer.testing import random_surfels

PARAMS = ("means", "quats", "scales", "opacities", "features")


def test_gradcheck_float64_all_parameters_and_outputs():
    scene = random_surfels(4, 2, 8, 6, seed=3, spread=1.0, depth_range=(0.6, 0.9), scale_range=(0.01, 0.03),
                           opacity_range=(0.3, 0.8))  # fmt: skip
    fixed = {k: v for k, v in scene.items() if k not in PARAMS}

    def render(*params):
        out = rasterize_surfels(**dict(zip(PARAMS, params)), **fixed, backend="reference")
        return out.features, out.depth, out.alpha, out.normals, out.distortion

    inputs = tuple(scene[k].clone().requires_grad_(True) for k in PARAMS)
    outs = render(*inputs)
    assert float(outs[2].detach().max()) > 0.3  # the surfels are in view
    assert torch.autograd.gradcheck(render, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_culling_by_depth_and_opacity():
    scene = random_surfels(6, 1, 16, 12, seed=1)
    scene["opacities"][0] = 1e-3  # below 1/255
    out = rasterize_surfels(**scene, far=0.9, backend="reference")
    z = out.meta["depths"]
    visible = out.meta["boxes"][:, 0] <= out.meta["boxes"][:, 1]
    assert not bool(visible[0]) and not bool(visible[z > 0.9].any())
    assert out.meta["num_visible"] == int(visible.sum()) < 6


def test_non_finite_rows_are_culled_without_nan():
    scene = random_surfels(12, 2, 16, 12, seed=2)
    scene["scales"][1, 0] = float("inf")
    scene["opacities"][2] = float("nan")
    params = {k: scene[k].clone().requires_grad_(True) for k in PARAMS}
    out = rasterize_surfels(**{**scene, **params}, backend="reference")
    assert out.meta["num_invalid"] == 2
    (out.features.sum() + out.depth.sum() + out.normals.sum() + out.distortion.sum()).backward()
    for k, p in params.items():
        assert bool(torch.isfinite(p.grad).all()), k
        assert float(p.grad[[1, 2]].abs().sum()) == 0.0, k


def test_expected_depth_divides_by_alpha_where_covered():
    scene = random_surfels(30, 1, 16, 12, seed=4)
    out = rasterize_surfels(**scene, backend="reference")
    z = out.expected_depth()
    covered = out.alpha >= 1e-6
    torch.testing.assert_close(z[covered], out.depth[covered] / out.alpha[covered])
    assert float(z[~covered].abs().sum()) == 0.0


def test_distortion_can_be_skipped():
    scene = random_surfels(20, 1, 12, 10, seed=5)
    out = rasterize_surfels(**scene, backend="reference", distortion=False)
    assert out.distortion.shape == (10, 12) and float(out.distortion.abs().sum()) == 0.0


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"means": torch.zeros(3, 2)}, "means.shape"),
        ({"quats": torch.zeros(3, 3)}, "quats.shape"),
        ({"scales": torch.zeros(3, 3)}, "scales.shape"),
        ({"opacities": torch.zeros(4)}, "opacities.shape"),
        ({"features": torch.zeros(3)}, "features.shape"),
        ({"scales": torch.zeros(3, 2, dtype=torch.float32)}, "scales.dtype"),
        ({"viewmat": torch.eye(3)}, "viewmat.shape"),
        ({"K": torch.zeros(3, 3)}, "K"),
        ({"width": 0}, "width"),
        ({"near": 0.0}, "near"),
        ({"far": 0.01}, "far"),
        ({"backend": "gsplat"}, "backend"),
    ],
)
def test_bad_input_is_rejected_with_the_field_name(change, field):
    scene = random_surfels(3, 2, 8, 6)
    scene = {**scene, **{k: (v.double() if isinstance(v, torch.Tensor) and k != "scales" else v)
                         for k, v in change.items()}}  # fmt: skip
    with pytest.raises(ValidationError) as err:
        rasterize_surfels(**{"backend": "reference", **scene})
    assert err.value.field == field
