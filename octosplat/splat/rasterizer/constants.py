"""Constants of the image formation model, shared by every rasterizer backend.

They are gsplat's (and 3DGS's) values, so that the CPU, reference and CUDA paths render the same
image; the compiled kernel receives them as arguments rather than repeating them.
"""

from __future__ import annotations

#: Low-pass dilation added to the diagonal of every projected 2D covariance, px^2.
EPS2D: float = 0.3

#: Pairs whose alpha is below this value are skipped (they neither add colour nor attenuate).
ALPHA_THRESHOLD: float = 1.0 / 255.0

#: Alpha of a single pair is clamped to this value (3DGS / SplaTAM; gsplat clamps at 0.999).
MAX_ALPHA: float = 0.99

#: A pixel stops compositing before the pair that would bring its transmittance to this value or
#: below (that pair is excluded, like gsplat and 3DGS).
TRANSMITTANCE_MIN: float = 1e-4

#: Cap on the per-axis extent of a Gaussian's screen box, in standard deviations. The box used is
#: ``min(EXTENT_CAP, sqrt(2 ln(opacity / ALPHA_THRESHOLD)))`` sigma per axis (gsplat's
#: opacity-aware extent): it holds every pixel whose alpha reaches ``ALPHA_THRESHOLD``, so the box
#: only saves work and never changes the image.
EXTENT_CAP: float = 3.33

#: Clamp on the projected ray direction used for the EWA Jacobian, as a fraction of the half field
#: of view beyond the image border (gsplat: 0.3 beyond the border).
JACOBIAN_FOV_MARGIN: float = 0.3
