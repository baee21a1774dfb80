"""Image losses of the mapping objective: L1, differentiable SSIM and their masked, weighted forms.

Pure functions on [H, W, C] (or [H, W]) float tensors; they know nothing about Gaussians.

Masks and weights follow one rule everywhere: ``mask`` [H, W] (bool) selects the pixels a loss is
averaged over, and ``pixel_weight`` [H, W] multiplies each pixel's loss without being normalised
away. So ``l1(pred, target, mask=F)`` is the mean error over the pixels of F, and
``l1(pred, target, pixel_weight=conf ** 2)`` is the mean over all pixels of ``conf^2 |pred - target|``
(uniformly low confidence lowers the loss, as the paper's semantic term intends).

SSIM is the 3DGS / SplaTAM form: 11x11 Gaussian window with sigma 1.5, C1 = 0.01^2,
C2 = 0.03^2, zero padding (the window sees zeros beyond the border), computed per channel. On
the CPU it runs as a compiled kernel with an analytic backward (``csrc/ssim.cpp``, built on
first use); the PyTorch autograd version beside it is the reference it is tested against.
With a mask, both images are multiplied by the mask first (pixels outside it cannot influence
the result) and the SSIM map is averaged over the masked pixels only.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from octosplat.core import native
from octosplat.core.errors import ValidationError
from octosplat.core.native import load_extension

log = logging.getLogger(__name__)

CSRC = Path(__file__).parent / "csrc"
_KERNEL_ERROR: str | None = None

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def _as_hwc(x: Tensor, name: str) -> Tensor:
    if x.ndim == 2:
        return x.unsqueeze(-1)
    if x.ndim != 3:
        raise ValidationError(name, f"shape {tuple(x.shape)}", "[H, W] or [H, W, C]")
    return x


def _check_pair(pred: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
    pred, target = _as_hwc(pred, "pred"), _as_hwc(target, "target")
    if pred.shape != target.shape:
        raise ValidationError(
            "target", f"shape {tuple(target.shape)}", f"the prediction's {tuple(pred.shape)}"
        )
    return pred, target


class _MeanOfThree(torch.autograd.Function):
    """Mean over the last dimension of size 3, as ``torch.mean`` computes it on the CPU
    (``((0 + x0) + x1) + x2) / 3``) without its reduction kernel, which is slow for three
    channels; the backward is ``mean``'s: ``grad / 3`` to each channel."""

    @staticmethod
    def forward(ctx: Any, x: Tensor) -> Tensor:
        ctx.shape = x.shape
        # The closing + 0 turns the -0 of three -0 into the +0 that a sum starting at 0 gives.
        return (x[..., 0] + x[..., 1]).add_(x[..., 2]).div_(3).add_(0.0)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> Tensor:
        return (grad / 3).unsqueeze(-1).expand(ctx.shape)


def _channel_mean(x: Tensor) -> Tensor:
    """[H, W] mean over the channels of ``x`` [H, W, C] (same values and gradient as
    ``x.mean(-1)``)."""
    if x.shape[-1] == 3 and x.device.type == "cpu":
        return _MeanOfThree.apply(x)
    return x.mean(-1)


def _reduce(per_pixel: Tensor, mask: Tensor | None, pixel_weight: Tensor | None) -> Tensor:
    """Mean of ``per_pixel`` [H, W] over ``mask`` (all pixels if None), weighted by ``pixel_weight``.

    An empty mask gives 0 (connected to the graph, so backward still works).
    """
    if pixel_weight is not None:
        if pixel_weight.shape != per_pixel.shape:
            raise ValidationError(
                "pixel_weight", f"shape {tuple(pixel_weight.shape)}", f"{tuple(per_pixel.shape)}"
            )
        per_pixel = per_pixel * pixel_weight
    if mask is None:
        return per_pixel.mean()
    if mask.shape != per_pixel.shape or mask.dtype != torch.bool:
        raise ValidationError("mask", f"{mask.dtype} {tuple(mask.shape)}", f"bool {tuple(per_pixel.shape)}")
    count = mask.sum()
    return torch.where(mask, per_pixel, per_pixel.new_zeros(())).sum() / count.clamp(min=1)


def l1(
    pred: Tensor, target: Tensor, mask: Tensor | None = None, pixel_weight: Tensor | None = None
) -> Tensor:
    """Mean absolute error, averaged over channels and over the pixels of ``mask``.

    Args:
        pred: [H, W, C] or [H, W] prediction.
        target: same shape.
        mask: [H, W] bool pixels to average over (None: all).
        pixel_weight: [H, W] per-pixel factor (not normalised; None: 1).

    Returns:
        Scalar tensor.
    """
    pred, target = _check_pair(pred, target)
    return _reduce(_channel_mean((pred - target).abs()), mask, pixel_weight)


@functools.lru_cache(maxsize=8)
def _window_1d(size: int, sigma: float, dtype: torch.dtype, device: str) -> Tensor:
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2.0
    g = torch.exp(-(x**2) / (2.0 * sigma**2))
    return (g / g.sum()).to(dtype=dtype, device=device)


def _blur_axis(x: Tensor, window: Tensor, dim: int) -> Tensor:
    """Correlate ``x`` with ``window`` along ``dim`` (zero padding, same size) by shifted sums."""
    k = window.numel()
    size = x.shape[dim]
    pad = [0, 0] * (x.ndim - 1 - dim % x.ndim) + [k // 2, k // 2]
    padded = F.pad(x, pad)
    out = padded.narrow(dim, 0, size) * float(window[0])
    for i in range(1, k):
        out.add_(padded.narrow(dim, i, size), alpha=float(window[i]))
    return out


def _separable_blur(x: Tensor, window: Tensor) -> Tensor:
    return _blur_axis(_blur_axis(x, window, -1), window, -2)


class _GaussianBlur(torch.autograd.Function):
    """Separable Gaussian blur of [B, H, W] with zero padding.

    The operator is linear and self-adjoint (a symmetric window, zero padding on both sides),
    so its backward is the same blur of the incoming gradient. Shifted in-place sums are ~20x
    faster than ``conv2d`` with an 11-tap kernel on the CPU.
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, window: Tensor) -> Tensor:
        ctx.save_for_backward(window)
        return _separable_blur(x, window)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        (window,) = ctx.saved_tensors
        return _separable_blur(grad.contiguous(), window), None


def _blur(x: Tensor, window: Tensor) -> Tensor:
    """Separable Gaussian blur of [B, H, W] with zero padding (same size out)."""
    return _GaussianBlur.apply(x, window)


KERNEL_NAME = "octosplat_ssim"


def build_ssim_kernel() -> Any:
    """Compile (first call) and load the SSIM extension.

    Raises:
        RuntimeError: when it cannot be built (the message holds the compiler's last lines).
    """
    return load_extension(KERNEL_NAME, [CSRC / "ssim.cpp"])


native.register_kernel(KERNEL_NAME, build_ssim_kernel)


def _ssim_kernel() -> Any:
    """The compiled SSIM extension, or None (logged once) when it cannot be built here."""
    global _KERNEL_ERROR
    if _KERNEL_ERROR is not None:
        return None
    try:
        return build_ssim_kernel()
    except RuntimeError as e:
        _KERNEL_ERROR = str(e)
        log.warning("the compiled SSIM kernel is unavailable, using the PyTorch reference: %s", e)
        return None


class _FusedSSIM(torch.autograd.Function):
    """SSIM map of masked [H, W, C] float32 CPU images with the compiled forward and analytic
    backward (gradient with respect to the prediction only)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, y: Tensor, mask: Tensor, window: Tensor) -> Tensor:
        kernel = _ssim_kernel()
        ssim, moments = kernel.ssim_forward(x, y, mask, window, SSIM_C1, SSIM_C2)
        ctx.save_for_backward(x, y, mask, moments, window)
        return ssim

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None, None]:
        x, y, mask, moments, window = ctx.saved_tensors
        dx = _ssim_kernel().ssim_backward(grad.contiguous(), x, y, mask, moments, window, SSIM_C1, SSIM_C2)
        return dx, None, None, None


def _use_kernel(pred: Tensor, target: Tensor, backend: str) -> bool:
    if backend not in ("auto", "cpu", "reference"):
        raise ValidationError("backend", backend, "'auto', 'cpu' or 'reference'")
    if backend == "reference":
        return False
    fits = pred.device.type == "cpu" and pred.dtype == torch.float32 and not target.requires_grad
    if backend == "cpu" and not fits:
        raise ValidationError("backend", "cpu", "float32 CPU images and a target without gradient")
    if not fits:
        return False
    if _ssim_kernel() is None:
        if backend == "cpu":
            raise RuntimeError(f"the compiled SSIM kernel is unavailable: {_KERNEL_ERROR}")
        return False
    return True


def _masked_ssim_map(pred: Tensor, target: Tensor, mask: Tensor | None, backend: str) -> Tensor:
    """SSIM map [H, W, C] of ``pred * mask`` against ``target * mask`` (no mask: the images)."""
    pred, target = _check_pair(pred, target)
    if mask is not None and (mask.shape != pred.shape[:2] or mask.dtype != torch.bool):
        raise ValidationError("mask", f"{mask.dtype} {tuple(mask.shape)}", f"bool {tuple(pred.shape[:2])}")
    window = _window_1d(SSIM_WINDOW, SSIM_SIGMA, pred.dtype, str(pred.device))
    if _use_kernel(pred, target, backend):
        m = pred.new_zeros(0) if mask is None else mask.to(pred.dtype).contiguous()
        return _FusedSSIM.apply(pred.contiguous(), target.contiguous(), m, window)
    if mask is not None:
        m = mask.unsqueeze(-1).to(pred.dtype)
        pred, target = pred * m, target * m
    c = pred.shape[-1]
    x, y = pred.permute(2, 0, 1), target.permute(2, 0, 1)
    stats = _blur(torch.cat([x, y, x * x, y * y, x * y]), window)
    mu_x, mu_y, xx, yy, xy = stats.split(c)
    mu_xx, mu_yy, mu_xy = mu_x * mu_x, mu_y * mu_y, mu_x * mu_y
    var_x, var_y, cov = xx - mu_xx, yy - mu_yy, xy - mu_xy
    num = (2.0 * mu_xy + SSIM_C1) * (2.0 * cov + SSIM_C2)
    den = (mu_xx + mu_yy + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return (num / den).permute(1, 2, 0)


def ssim_map(pred: Tensor, target: Tensor, backend: str = "auto") -> Tensor:
    """Per-pixel SSIM [H, W, C] of two images [H, W, C] (or [H, W] -> [H, W, 1]).

    Args:
        pred: the prediction (gradients flow into it).
        target: the reference image.
        backend: ``"auto"`` (the compiled CPU kernel for float32 CPU images whose target needs no
            gradient, else PyTorch), ``"cpu"`` (the kernel, or an error) or ``"reference"``
            (PyTorch autograd; the specification the kernel is tested against).
    """
    return _masked_ssim_map(pred, target, None, backend)


def ssim(pred: Tensor, target: Tensor, mask: Tensor | None = None, backend: str = "auto") -> Tensor:
    """Mean SSIM of two images [H, W, C]; with ``mask`` [H, W] both images are masked first and
    the SSIM map is averaged over the masked pixels."""
    return _reduce(_channel_mean(_masked_ssim_map(pred, target, mask, backend)), mask, None)


def dssim(
    pred: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    pixel_weight: Tensor | None = None,
    backend: str = "auto",
) -> Tensor:
    """Structural dissimilarity ``1 - SSIM``, masked and weighted like :func:`l1`."""
    return _reduce(1.0 - _channel_mean(_masked_ssim_map(pred, target, mask, backend)), mask, pixel_weight)


def photometric(
    pred: Tensor,
    target: Tensor,
    alpha: float = 0.8,
    mask: Tensor | None = None,
    pixel_weight: Tensor | None = None,
) -> Tensor:
    """``alpha * L1 + (1 - alpha) * (1 - SSIM)``, the colour loss of 3DGS, SplaTAM and the paper.

    ``alpha = 1`` is a pure L1 loss (the SSIM is not computed).
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValidationError("alpha", alpha, "a value in [0, 1]")
    loss = l1(pred, target, mask, pixel_weight)
    if alpha < 1.0:
        loss = alpha * loss + (1.0 - alpha) * dssim(pred, target, mask, pixel_weight)
    return loss


def psnr(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Peak signal-to-noise ratio in dB for images in [0, 1], over ``mask`` (all pixels if None)."""
    pred, target = _check_pair(pred, target)
    mse = _reduce(_channel_mean((pred - target) ** 2), mask, None)
    return -10.0 * torch.log10(mse.clamp(min=1e-12))
