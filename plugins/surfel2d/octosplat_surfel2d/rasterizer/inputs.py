"""Checks and normalises the arguments of :func:`octosplat_surfel2d.rasterizer.rasterize_surfels`.

Every backend receives the same validated :class:`SurfelInputs`; a malformed argument raises a
:class:`~octosplat.core.errors.ValidationError` naming it, before any work is done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError

BACKENDS: tuple[str, ...] = ("auto", "cpu", "reference")


@dataclass
class SurfelInputs:
    """Validated rasterizer arguments (shapes as documented on ``rasterize_surfels``).

    Attributes:
        means: [N, 3] surfel centres, world frame, metres.
        quats: [N, 4] wxyz rotations (tangent u, tangent v, normal = rotation columns).
        scales: [N, 2] standard deviations along the two tangents, metres.
        opacities: [N] opacities in (0, 1).
        features: [N, D] per-surfel channels.
        viewmat: [4, 4] world-to-camera transform, OpenCV camera axes.
        K: [3, 3] pixel intrinsics.
        width: image width, px.
        height: image height, px.
        near: near plane, metres.
        far: far plane, metres.
        screened: [N] bool, rows culled because a value was not finite (opacity set to 0, the
            bad values replaced by finite stand-ins), or None when there was none.
    """

    means: Tensor
    quats: Tensor
    scales: Tensor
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
    def num_surfels(self) -> int:
        """N, the number of surfels given."""
        return int(self.means.shape[0])

    @property
    def num_invalid(self) -> int:
        """Surfels culled for a non-finite value or a zero quaternion."""
        return 0 if self.screened is None else int(self.screened.sum())


def _tensor(name: str, value: object) -> Tensor:
    if not isinstance(value, Tensor):
        raise ValidationError(name, type(value).__name__, "a torch.Tensor")
    if not value.is_floating_point():
        raise ValidationError(f"{name}.dtype", value.dtype, "a floating point dtype")
    return value


def _rows(name: str, value: Tensor, n: int, cols: int) -> None:
    if value.ndim != 2 or value.shape[0] != n or value.shape[1] != cols:
        raise ValidationError(f"{name}.shape", tuple(value.shape), f"[{n}, {cols}]")


def validate_inputs(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    features: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    near: float,
    far: float,
    backend: str,
) -> SurfelInputs:
    """Check shapes, dtypes, devices and camera values; return the normalised arguments.

    Rows with a non-finite value (or a zero quaternion) are culled rather than rejected, so one
    bad surfel never stops an optimisation nor puts NaN into an image or a gradient.

    Raises:
        ValidationError: naming the first offending argument.
    """
    if backend not in BACKENDS:
        raise ValidationError("backend", backend, f"one of {list(BACKENDS)}")
    means = _tensor("means", means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise ValidationError("means.shape", tuple(means.shape), "[N, 3]")
    n = int(means.shape[0])
    quats = _tensor("quats", quats)
    _rows("quats", quats, n, 4)
    scales = _tensor("scales", scales)
    _rows("scales", scales, n, 2)
    opacities = _tensor("opacities", opacities)
    if opacities.ndim == 2 and opacities.shape[1] == 1:
        opacities = opacities.reshape(-1)
    if opacities.ndim != 1 or opacities.shape[0] != n:
        raise ValidationError("opacities.shape", tuple(opacities.shape), f"[{n}] or [{n}, 1]")
    features = _tensor("features", features)
    if features.ndim != 2 or features.shape[0] != n:
        raise ValidationError("features.shape", tuple(features.shape), f"[{n}, D]")
    for name, value in (
        ("quats", quats),
        ("scales", scales),
        ("opacities", opacities),
        ("features", features),
    ):
        if value.dtype != means.dtype:
            raise ValidationError(f"{name}.dtype", value.dtype, f"{means.dtype} like means")
        if value.device != means.device:
            raise ValidationError(f"{name}.device", str(value.device), f"{means.device} like means")
    viewmat = _tensor("viewmat", viewmat)
    if tuple(viewmat.shape) != (4, 4):
        raise ValidationError("viewmat.shape", tuple(viewmat.shape), "[4, 4]")
    K = _tensor("K", K)
    if tuple(K.shape) != (3, 3):
        raise ValidationError("K.shape", tuple(K.shape), "[3, 3]")
    viewmat = viewmat.detach().to(device=means.device, dtype=means.dtype)
    K = K.detach().to(device=means.device, dtype=means.dtype)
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
    inp = SurfelInputs(means, quats, scales, opacities, features, viewmat, K, width, height, near_f, far_f)
    return _screen_non_finite(inp)


def _screen_non_finite(inp: SurfelInputs) -> SurfelInputs:
    """Cull rows with a non-finite value or a zero quaternion: opacity 0 (below the alpha
    threshold, so every backend culls them) and finite stand-ins, so no NaN reaches a gradient."""
    good = torch.isfinite(inp.means).all(-1) & torch.isfinite(inp.scales).all(-1)
    good &= torch.isfinite(inp.quats).all(-1) & (inp.quats.detach().square().sum(-1) > 1e-24)
    good &= torch.isfinite(inp.opacities) & torch.isfinite(inp.features).all(-1)
    if bool(good.all()):
        return inp
    keep = good[:, None]
    unit = torch.zeros_like(inp.quats)
    unit[:, 0] = 1.0
    inp.means = torch.where(keep, inp.means, torch.zeros_like(inp.means))
    inp.quats = torch.where(keep, inp.quats, unit)
    inp.scales = torch.where(keep, inp.scales, torch.ones_like(inp.scales))
    inp.opacities = torch.where(good, inp.opacities, torch.zeros_like(inp.opacities))
    inp.features = torch.where(keep, inp.features, torch.zeros_like(inp.features))
    inp.screened = ~good
    return inp
