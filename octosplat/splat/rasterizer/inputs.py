"""Checks and normalises the arguments of :func:`octosplat.splat.rasterizer.rasterize`.

Every backend receives the same validated :class:`RasterInputs`; malformed arguments raise a
:class:`~octosplat.core.errors.ValidationError` that names the argument, before any work is done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError

BACKENDS: tuple[str, ...] = ("auto", "cpu", "reference", "gsplat")


@dataclass
class RasterInputs:
    """Validated rasterizer arguments (shapes as documented on ``rasterize``).

    Attributes:
        means: [N, 3] world positions, metres.
        scales: [N, 3] standard deviations, metres (an [N, 1] input is expanded).
        quats: [N, 4] wxyz rotations, or None for axis-aligned (identity) Gaussians.
        opacities: [N] opacities (an [N, 1] input is flattened).
        features: [N, D] per-Gaussian channels.
        viewmat: [4, 4] world-to-camera transform, OpenCV camera axes.
        K: [3, 3] pixel intrinsics.
        width: image width, px.
        height: image height, px.
        near: near plane, metres (camera z).
        far: far plane, metres (camera z).
        screened: [N] bool, rows culled before rendering because a value was not finite (their
            opacity is set to 0 and the bad values to finite stand-ins), or None when none was.
    """

    means: Tensor
    scales: Tensor
    quats: Tensor | None
    opacities: Tensor
    features: Tensor
    viewmat: Tensor
    K: Tensor
    width: int
    height: int
    near: float
    far: float
    screened: Tensor | None = None

    @property
    def num_gaussians(self) -> int:
        """N, the number of Gaussians given."""
        return int(self.means.shape[0])

    @property
    def num_channels(self) -> int:
        """D, the number of feature channels."""
        return int(self.features.shape[1])


def _check_tensor(name: str, value: object) -> Tensor:
    if not isinstance(value, Tensor):
        raise ValidationError(name, type(value).__name__, "a torch.Tensor")
    if not value.is_floating_point():
        raise ValidationError(f"{name}.dtype", value.dtype, "a floating point dtype")
    return value


def _check_rows(name: str, value: Tensor, n: int, cols: tuple[int, ...]) -> None:
    if value.ndim != 2 or value.shape[0] != n or value.shape[1] not in cols:
        want = " or ".join(f"[{n}, {c}]" for c in cols)
        raise ValidationError(f"{name}.shape", tuple(value.shape), want)


def validate_inputs(
    means: Tensor,
    scales: Tensor,
    quats: Tensor | None,
    opacities: Tensor,
    features: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    near: float,
    far: float,
    backend: str,
) -> RasterInputs:
    """Check shapes, dtypes, devices and camera values; return the normalised arguments.

    A Gaussian with a non-finite value is culled by every backend (radius 0, zero gradients) and
    counted in ``meta["num_invalid"]``, so one bad Gaussian never stops a long optimisation nor
    puts NaN into an image: non-finite features are screened here, the geometry by the backends.

    Raises:
        ValidationError: naming the first offending argument.
    """
    if backend not in BACKENDS:
        raise ValidationError("backend", backend, f"one of {list(BACKENDS)}")
    means = _check_tensor("means", means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise ValidationError("means.shape", tuple(means.shape), "[N, 3]")
    n = int(means.shape[0])
    dtype, device = means.dtype, means.device
    scales = _check_tensor("scales", scales)
    _check_rows("scales", scales, n, (1, 3))
    if scales.shape[1] == 1:
        scales = scales.expand(n, 3)
    if quats is not None:
        quats = _check_tensor("quats", quats)
        _check_rows("quats", quats, n, (4,))
    opacities = _check_tensor("opacities", opacities)
    if opacities.ndim == 2 and opacities.shape[1] == 1:
        opacities = opacities.reshape(-1)
    if opacities.ndim != 1 or opacities.shape[0] != n:
        raise ValidationError("opacities.shape", tuple(opacities.shape), f"[{n}] or [{n}, 1]")
    features = _check_tensor("features", features)
    if features.ndim != 2 or features.shape[0] != n:
        raise ValidationError("features.shape", tuple(features.shape), f"[{n}, D]")
    named = {"scales": scales, "quats": quats, "opacities": opacities, "features": features}
    for name, value in named.items():
        if value is None:
            continue
        if value.dtype != dtype:
            raise ValidationError(f"{name}.dtype", value.dtype, f"{dtype} like means")
        if value.device != device:
            raise ValidationError(f"{name}.device", str(value.device), f"{device} like means")
    viewmat = _check_tensor("viewmat", viewmat)
    if tuple(viewmat.shape) != (4, 4):
        raise ValidationError("viewmat.shape", tuple(viewmat.shape), "[4, 4]")
    K = _check_tensor("K", K)
    if tuple(K.shape) != (3, 3):
        raise ValidationError("K.shape", tuple(K.shape), "[3, 3]")
    viewmat = viewmat.detach().to(device=device, dtype=dtype)
    K = K.detach().to(device=device, dtype=dtype)
    if not bool(torch.isfinite(viewmat).all()):
        raise ValidationError("viewmat", viewmat.tolist(), "finite values")
    if not bool(torch.isfinite(K).all()) or float(K[0, 0]) <= 0 or float(K[1, 1]) <= 0:
        raise ValidationError("K", K.tolist(), "finite values with fx > 0 and fy > 0")
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValidationError(name, value, "a positive int (pixels)")
    near_f, far_f = float(near), float(far)
    if not (math.isfinite(near_f) and near_f > 0):
        raise ValidationError("near", near, "a finite value > 0 (metres)")
    if not (far_f > near_f):
        raise ValidationError("far", far, f"a value > near = {near_f} (metres)")
    inp = RasterInputs(
        means=means,
        scales=scales,
        quats=quats,
        opacities=opacities,
        features=features,
        viewmat=viewmat,
        K=K,
        width=width,
        height=height,
        near=near_f,
        far=far_f,
    )
    return screen_non_finite(inp, geometry=False)


def screen_non_finite(inp: RasterInputs, geometry: bool) -> RasterInputs:
    """Cull rows with a non-finite feature (and, if ``geometry``, a non-finite parameter or a zero
    quaternion): their opacity becomes 0 and the bad values finite stand-ins, so no NaN reaches
    an image or a gradient. Costs one reduction per tensor when everything is finite."""
    bad = None
    if not bool(torch.isfinite(inp.features).all()):
        bad = ~torch.isfinite(inp.features).all(dim=-1)
    if geometry:
        rows = torch.isfinite(inp.means).all(-1) & torch.isfinite(inp.scales).all(-1)
        rows &= torch.isfinite(inp.opacities)
        if inp.quats is not None:
            rows &= torch.isfinite(inp.quats).all(-1) & (inp.quats.detach().square().sum(-1) > 1e-24)
        if not bool(rows.all()):
            bad = ~rows if bad is None else bad | ~rows
    if bad is None:
        return inp
    keep = ~bad
    inp.features = torch.where(keep[:, None], inp.features, torch.zeros_like(inp.features))
    inp.opacities = torch.where(keep, inp.opacities, torch.zeros_like(inp.opacities))
    if geometry:
        inp.means = torch.where(keep[:, None], inp.means, torch.zeros_like(inp.means))
        inp.scales = torch.where(keep[:, None], inp.scales, torch.ones_like(inp.scales))
        if inp.quats is not None:
            unit = torch.zeros_like(inp.quats)
            unit[:, 0] = 1.0
            inp.quats = torch.where(keep[:, None], inp.quats, unit)
    inp.screened = bad if inp.screened is None else inp.screened | bad
    return inp


def count_invalid(invalid: Tensor, inp: RasterInputs) -> int:
    """Number of Gaussians culled for a non-finite value: a backend's own flags or screened rows."""
    if inp.screened is not None:
        invalid = invalid | inp.screened
    return int(invalid.sum())
