"""Checks and normalises the arguments of :func:`octosplat.splat.rasterizer.rasterize`.

Every backend receives the same validated :class:`RasterInputs`; malformed arguments raise a
:class:`~octosplat.core.errors.ValidationError` that names the argument, before any work is done.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, TypeVar

import torch
from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.splat.finite import all_finite
from octosplat.splat.rasterizer.camera_inputs import check_tensor, validate_camera

BACKENDS: tuple[str, ...] = ("auto", "cpu", "reference", "gsplat")


@dataclass
class RasterInputs:
    """Validated rasterizer arguments (shapes as documented on ``rasterize``).

    Attributes:
        means: [N, 3] world positions, metres.
        scales: [N, 3] standard deviations, metres, or [N, 1] for isotropic Gaussians (one
            standard deviation for the three axes; kept as given, so that a backend can use it
            as it is).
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


def check_means(means: object) -> tuple[Tensor, int]:
    """Return the [N, 3] centres and N.

    Raises:
        ValidationError: on ``means`` (not a float tensor) or ``means.shape``.
    """
    means = check_tensor("means", means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise ValidationError("means.shape", tuple(means.shape), "[N, 3]")
    return means, int(means.shape[0])


def check_rows(name: str, value: object, n: int, cols: tuple[int, ...]) -> Tensor:
    """Return ``value``, a float tensor of shape [n, c] with c in ``cols``.

    Raises:
        ValidationError: on ``name`` or ``name.dtype`` (not a float tensor), or on ``name.shape``,
            listing the accepted shapes.
    """
    value = check_tensor(name, value)
    if value.ndim != 2 or value.shape[0] != n or value.shape[1] not in cols:
        want = " or ".join(f"[{n}, {c}]" for c in cols)
        raise ValidationError(f"{name}.shape", tuple(value.shape), want)
    return value


def check_opacities(opacities: object, n: int) -> Tensor:
    """Return the [n] opacities (an [n, 1] input is flattened).

    Raises:
        ValidationError: on ``opacities`` (not a float tensor) or ``opacities.shape``.
    """
    opacities = check_tensor("opacities", opacities)
    if opacities.ndim == 2 and opacities.shape[1] == 1:
        opacities = opacities.reshape(-1)
    if opacities.ndim != 1 or opacities.shape[0] != n:
        raise ValidationError("opacities.shape", tuple(opacities.shape), f"[{n}] or [{n}, 1]")
    return opacities


def check_features(features: object, n: int) -> Tensor:
    """Return the [n, D] features.

    Raises:
        ValidationError: on ``features`` (not a float tensor) or ``features.shape``.
    """
    features = check_tensor("features", features)
    if features.ndim != 2 or features.shape[0] != n:
        raise ValidationError("features.shape", tuple(features.shape), f"[{n}, D]")
    return features


def check_like_means(means: Tensor, named: dict[str, Tensor | None]) -> None:
    """Require every tensor of ``named`` (None entries are skipped) to share the dtype and device
    of ``means``, checked in the dict's order.

    Raises:
        ValidationError: on ``<name>.dtype`` or ``<name>.device`` of the first that differs.
    """
    dtype, device = means.dtype, means.device
    for name, value in named.items():
        if value is None:
            continue
        if value.dtype != dtype:
            raise ValidationError(f"{name}.dtype", value.dtype, f"{dtype} like means")
        if value.device != device:
            raise ValidationError(f"{name}.device", str(value.device), f"{device} like means")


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
    means, n = check_means(means)
    scales = check_rows("scales", scales, n, (1, 3))
    if quats is not None:
        quats = check_rows("quats", quats, n, (4,))
    opacities = check_opacities(opacities, n)
    features = check_features(features, n)
    check_like_means(means, {"scales": scales, "quats": quats, "opacities": opacities, "features": features})
    camera = validate_camera(viewmat, K, width, height, near, far, dtype=means.dtype, device=means.device)
    inp = RasterInputs(
        means=means,
        scales=scales,
        quats=quats,
        opacities=opacities,
        features=features,
        viewmat=camera.viewmat,
        K=camera.K,
        width=camera.width,
        height=camera.height,
        near=camera.near,
        far=camera.far,
    )
    return screen_non_finite(inp, geometry=False)


class ScreenedRows(Protocol):
    """Per-primitive tensors that :func:`screen_non_finite` reads and replaces: [N, 3] ``means``,
    [N, S] ``scales``, [N, 4] ``quats`` (or None), [N] ``opacities``, [N, D] ``features`` and
    the [N] bool ``screened`` mask (or None). :class:`RasterInputs` is one; so is a plugin's
    input record for another primitive with the same fields."""

    means: Tensor
    scales: Tensor
    quats: Tensor | None
    opacities: Tensor
    features: Tensor
    screened: Tensor | None


Rows = TypeVar("Rows", bound=ScreenedRows)


def screen_non_finite(inp: Rows, geometry: bool) -> Rows:
    """Cull rows with a non-finite feature (and, if ``geometry``, a non-finite parameter or a zero
    quaternion): their opacity becomes 0 and the bad values finite stand-ins (means 0, scales 1,
    the identity quaternion, features 0), so no NaN reaches an image or a gradient. Costs one
    reduction per tensor when everything is finite. Updates ``inp`` in place and returns it."""
    bad = None if all_finite(inp.features) else ~torch.isfinite(inp.features).all(dim=-1)
    if geometry and not (
        all_finite(inp.means, inp.scales, inp.opacities, inp.quats)
        and (inp.quats is None or bool((inp.quats.detach().square().sum(-1) > 1e-24).all()))
    ):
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
