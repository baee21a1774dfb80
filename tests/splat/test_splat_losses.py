"""L1 / SSIM losses: the 3DGS SSIM definition, mask and weight semantics, gradients."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from octosplat.core.errors import ValidationError
from octosplat.splat import losses


def _ssim_2d_reference(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """SSIM map [H, W, C] with an explicit 11x11 window and grouped 2D convolution."""
    g = torch.exp(-((torch.arange(11, dtype=torch.float64) - 5.0) ** 2) / (2 * 1.5**2))
    g = g / g.sum()
    w2 = (g[:, None] * g[None, :]).to(x.dtype)
    c = x.shape[-1]
    kernel = w2.expand(c, 1, 11, 11).contiguous()

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(t.permute(2, 0, 1)[None], kernel, padding=5, groups=c)[0].permute(1, 2, 0)

    mx, my = blur(x), blur(y)
    sxx, syy, sxy = blur(x * x) - mx**2, blur(y * y) - my**2, blur(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx**2 + my**2 + c1) * (sxx + syy + c2))


def _images(h: int = 24, w: int = 32, c: int = 3, seed: int = 0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(h, w, c, generator=g, dtype=dtype)
    y = (x + 0.1 * torch.randn(h, w, c, generator=g, dtype=dtype)).clamp(0, 1)
    return x, y


def test_ssim_map_matches_the_2d_window_definition() -> None:
    x, y = _images(dtype=torch.float64)
    assert torch.allclose(losses.ssim_map(x, y), _ssim_2d_reference(x, y), atol=1e-10)


@pytest.mark.parametrize("shape", [(24, 32, 3), (5, 7, 1), (13, 40, 2), (31, 9, 3)])
def test_compiled_ssim_matches_the_reference_in_values_and_gradients(shape) -> None:
    x, y = _images(*shape)
    x.requires_grad_(True)
    fast = losses.ssim_map(x, y, backend="cpu")
    slow = losses.ssim_map(x, y, backend="reference")
    assert torch.allclose(fast, slow, atol=2e-6)
    upstream = torch.randn(fast.shape, generator=torch.Generator().manual_seed(1))
    (g_fast,) = torch.autograd.grad((fast * upstream).sum(), x)
    (g_slow,) = torch.autograd.grad((slow * upstream).sum(), x)
    assert torch.allclose(g_fast, g_slow, rtol=1e-4, atol=1e-5 * float(g_slow.abs().max()))


@pytest.mark.parametrize("shape", [(24, 32, 3), (6, 13, 1), (17, 11, 3)])
def test_compiled_masked_dssim_matches_the_reference(shape) -> None:
    x, y = _images(*shape, seed=4)
    x.requires_grad_(True)
    g = torch.Generator().manual_seed(5)
    mask = torch.rand(shape[:2], generator=g) > 0.4
    weight = torch.rand(shape[:2], generator=g)
    fast = losses.dssim(x, y, mask, weight, backend="cpu")
    slow = losses.dssim(x, y, mask, weight, backend="reference")
    assert torch.allclose(fast, slow, atol=1e-6)
    (g_fast,) = torch.autograd.grad(fast, x)
    (g_slow,) = torch.autograd.grad(slow, x)
    assert torch.allclose(g_fast, g_slow, rtol=1e-4, atol=1e-5 * float(g_slow.abs().max()))
    assert torch.count_nonzero(g_fast[~mask]) == 0


def test_compiled_ssim_is_chosen_only_where_it_applies() -> None:
    x, y = _images()
    x64, y64 = x.double(), y.double()
    assert torch.allclose(losses.ssim_map(x64, y64).float(), losses.ssim_map(x, y), atol=1e-5)
    with pytest.raises(ValidationError, match="backend"):
        losses.ssim_map(x64, y64, backend="cpu")
    with pytest.raises(ValidationError, match="backend"):
        losses.ssim_map(x, y, backend="gpu")
    target = y.clone().requires_grad_(True)
    losses.ssim_map(x, target).sum().backward()  # a target with gradient takes the reference path
    assert target.grad is not None


def test_ssim_of_identical_images_is_one_and_drops_with_noise() -> None:
    x, y = _images()
    assert float(losses.ssim(x, x)) == pytest.approx(1.0, abs=1e-5)
    noisier = (x + 0.3 * torch.randn_like(x)).clamp(0, 1)
    assert float(losses.ssim(x, y)) > float(losses.ssim(x, noisier))
    assert float(losses.dssim(x, x)) == pytest.approx(0.0, abs=1e-5)


def test_ssim_gradient_matches_finite_differences() -> None:
    x, y = _images(8, 9, 2, dtype=torch.float64)
    x.requires_grad_(True)
    mask = torch.zeros(8, 9, dtype=torch.bool)
    mask[2:7, 1:6] = True
    assert torch.autograd.gradcheck(lambda a: losses.dssim(a, y, mask), (x,))


def test_l1_mask_averages_over_masked_pixels_only() -> None:
    x, y = _images()
    mask = torch.zeros(x.shape[:2], dtype=torch.bool)
    mask[3:10, 5:20] = True
    expected = (x - y).abs()[mask].mean()
    assert torch.allclose(losses.l1(x, y, mask), expected)


def test_pixel_weight_scales_without_renormalising() -> None:
    x, y = _images()
    half = torch.full(x.shape[:2], 0.5)
    assert torch.allclose(losses.l1(x, y, pixel_weight=half), 0.5 * losses.l1(x, y))
    weight = torch.rand(x.shape[:2])
    assert torch.allclose(losses.l1(x, y, pixel_weight=weight), (weight[..., None] * (x - y).abs()).mean())


def test_masked_ssim_ignores_pixels_outside_the_mask() -> None:
    x, y = _images()
    mask = torch.zeros(x.shape[:2], dtype=torch.bool)
    mask[:, :12] = True
    other = x.clone()
    other[:, 12:] = torch.rand_like(other[:, 12:])
    assert torch.allclose(losses.dssim(x, y, mask), losses.dssim(other, y, mask))
    pred = x.clone().requires_grad_(True)
    losses.photometric(pred, y, 0.8, mask).backward()
    assert torch.count_nonzero(pred.grad[:, 12:]) == 0
    assert torch.count_nonzero(pred.grad[:, :12]) > 0


def test_empty_mask_gives_zero_and_backward_works() -> None:
    x, y = _images()
    pred = x.clone().requires_grad_(True)
    loss = losses.photometric(pred, y, 0.8, torch.zeros(x.shape[:2], dtype=torch.bool))
    assert float(loss.detach()) == 0.0
    loss.backward()
    assert torch.count_nonzero(pred.grad) == 0


def test_photometric_mixes_l1_and_dssim() -> None:
    x, y = _images()
    assert torch.allclose(losses.photometric(x, y, 1.0), losses.l1(x, y))
    mixed = 0.8 * losses.l1(x, y) + 0.2 * losses.dssim(x, y)
    assert torch.allclose(losses.photometric(x, y, 0.8), mixed)
    with pytest.raises(ValidationError, match="alpha"):
        losses.photometric(x, y, 1.5)


def test_depth_images_without_channels_are_accepted() -> None:
    d = torch.rand(10, 12)
    assert torch.allclose(losses.l1(d, d + 0.25), torch.tensor(0.25))
    assert losses.ssim_map(d, d).shape == (10, 12, 1)


def test_shape_mismatch_is_an_error() -> None:
    with pytest.raises(ValidationError, match="target"):
        losses.l1(torch.zeros(4, 4, 3), torch.zeros(4, 5, 3))
    with pytest.raises(ValidationError, match="mask"):
        losses.l1(torch.zeros(4, 4, 3), torch.zeros(4, 4, 3), mask=torch.ones(4, 4))


def test_psnr_of_a_known_error() -> None:
    x = torch.zeros(8, 8, 3)
    assert float(losses.psnr(x + 0.1, x)) == pytest.approx(-10 * math.log10(0.01), rel=1e-5)


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Equal values, NaN where the other is NaN, and the same sign of every zero."""
    same = (a == b) | (a.isnan() & b.isnan())
    return bool(same.all()) and torch.equal(torch.signbit(a), torch.signbit(b))


@pytest.mark.parametrize("shape", [(36, 48, 3), (7, 5, 3), (9, 11, 1), (6, 4, 6)])
def test_channel_mean_is_torch_mean_bit_for_bit(shape) -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(shape, generator=g) * torch.logspace(-7, 3, shape[1])[None, :, None]
    x[0, 0] = -0.0
    x[0, 1, 0] = float("inf")
    x[1, 1, -1] = float("nan")
    x.requires_grad_(True)
    grad = torch.randn(shape[:2], generator=g)
    grad[0, 2] = -0.0
    expected = x.mean(-1)
    (expected_grad,) = torch.autograd.grad(expected, x, grad)
    got = losses._channel_mean(x)
    (got_grad,) = torch.autograd.grad(got, x, grad)
    assert got.shape == expected.shape
    assert _same_bits(got, expected)
    assert _same_bits(got_grad, expected_grad)
