"""OctoSplat: active semantic 3D mapping for horticultural robots.

A low-resolution semantic occupancy map drives exploration, information gain and collision
checks; semantic Gaussian Splatting gives the detailed reconstruction of fruits.
"""

import os as _os

__version__ = "0.1.0"

# OpenMP threads that busy-wait stall every parallel region when cores are shared (other
# processes, or our own parallel occupancy and splat mapping): wait passively unless the user
# chose otherwise. Must happen before torch (libgomp) is loaded.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from octosplat.hookspecs import hookimpl  # noqa: E402

__all__ = ["__version__", "hookimpl"]
