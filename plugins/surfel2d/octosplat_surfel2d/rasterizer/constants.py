"""Constants of the surfel image formation model, shared by the reference and the CPU kernel.

Compositing thresholds are the core rasterizer's (and 3DGS's); the low-pass filter is 2DGS's.
The kernel receives them as arguments rather than repeating them.
"""

from __future__ import annotations

import math

from octosplat.splat.rasterizer.constants import ALPHA_THRESHOLD, MAX_ALPHA, TRANSMITTANCE_MIN

__all__ = [
    "ALPHA_THRESHOLD",
    "BOX_PAD",
    "DEFAULT_FAR",
    "DEFAULT_NEAR",
    "FILTER_INV_SQUARE",
    "FILTER_SIGMA",
    "MAX_ALPHA",
    "TRANSMITTANCE_MIN",
]

#: Standard deviation of the screen-space low-pass filter, px (2DGS: sqrt(2) / 2).
FILTER_SIGMA: float = math.sqrt(2.0) / 2.0

#: 1 / FILTER_SIGMA^2: the filter's squared distance is ``FILTER_INV_SQUARE * |x - c|^2``.
FILTER_INV_SQUARE: float = 1.0 / (FILTER_SIGMA * FILTER_SIGMA)

#: Default near plane, metres: surfel centres nearer than this are culled and ray hits nearer
#: than this are skipped. 2DGS hard-codes 0.2 m, which hides most of a close manipulator view.
DEFAULT_NEAR: float = 0.05

#: Default far plane, metres (camera z of the centre).
DEFAULT_FAR: float = 100.0

#: Padding of a surfel's screen box, px. The box already holds every pixel whose alpha reaches
#: ALPHA_THRESHOLD; the pad absorbs float32 rounding at its edge (far below 0.05 px; it only costs
#: work: about 1 px^2 per pixel of perimeter).
BOX_PAD: float = 0.05
