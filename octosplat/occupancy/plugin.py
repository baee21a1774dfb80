"""Registers the occupancy maps of the core distribution: ``semantic_voxels`` and ``octomap``."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_occupancy_maps(register):
    """Register the semantic voxel map and the OctoMap (pyoctomap) reference map."""
    from octosplat.occupancy.octomap_map import OctoMapOccupancy
    from octosplat.occupancy.semantic_voxels import SemanticVoxelMap

    register(SemanticVoxelMap)
    register(OctoMapOccupancy)
