"""Checks and normalises the arguments of :func:`octosplat_surfel2d.rasterizer.rasterize_surfels`.

Every backend receives the same validated :class:`SurfelInputs`; a malformed argument raises a
:class:`~octosplat.core.errors.ValidationError` naming it, before any work is done.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from octosplat.core.errors import ValidationError
from octosplat.splat.rasterizer.camera_inputs import validate_camera
from octosplat.splat.rasterizer.inputs import (
    check_features,
    check_like_means,
    check_means,
    check_opacities,
    check_rows,
    screen_non_finite,
)

BACKENDS: tuple[str, ...] = ("auto", "cpu", "gsplat", "reference")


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
    bad surfel never stops an optimisation nor puts NaN into an image or a gradient: opacity 0
    (below the alpha threshold, so every backend culls them) and finite stand-ins.

    Raises:
        ValidationError: naming the first offending argument.
    """
    if backend not in BACKENDS:
        raise ValidationError("backend", backend, f"one of {list(BACKENDS)}")
    means, n = check_means(means)
    quats = check_rows("quats", quats, n, (4,))
    scales = check_rows("scales", scales, n, (2,))
    opacities = check_opacities(opacities, n)
    features = check_features(features, n)
    check_like_means(means, {"quats": quats, "scales": scales, "opacities": opacities, "features": features})
    camera = validate_camera(viewmat, K, width, height, near, far, dtype=means.dtype, device=means.device)
    inp = SurfelInputs(means, quats, scales, opacities, features, *camera)
    return screen_non_finite(inp, geometry=True)
