"""Semantic occupancy maps: the ``semantic_voxels`` map and the ``octomap`` reference (pyoctomap).

The public names are imported on first access, so loading the plugin entry point
(``octosplat.occupancy.plugin``) imports neither the map nor its compiled kernels.
"""

import importlib
from typing import Any

_EXPORTS = {
    "SemanticSensorModel": "octosplat.occupancy.sensor_model",
    "SemanticVoxelConfig": "octosplat.occupancy.semantic_voxels",
    "SemanticVoxelMap": "octosplat.occupancy.semantic_voxels",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
