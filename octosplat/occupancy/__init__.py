"""Semantic occupancy maps: the ``semantic_voxels`` map and the ``octomap`` reference (pyoctomap).

Importing this package registers the compiled voxel kernels with ``octosplat doctor``.
"""

from octosplat.occupancy import kernels as _kernels  # noqa: F401  (registers the kernel build)
from octosplat.occupancy.semantic_voxels import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.occupancy.sensor_model import SemanticSensorModel

__all__ = ["SemanticSensorModel", "SemanticVoxelConfig", "SemanticVoxelMap"]
