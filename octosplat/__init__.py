"""OctoSplat: active semantic 3D mapping for horticultural robots.

A low-resolution semantic occupancy map drives exploration, information gain and collision
checks; semantic Gaussian Splatting gives the detailed reconstruction of fruits.
"""

__version__ = "0.1.0"

from octosplat.hookspecs import hookimpl  # noqa: E402

__all__ = ["__version__", "hookimpl"]
