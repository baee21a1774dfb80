"""Registers the occupancy maps of the core distribution: ``semantic_voxels`` and ``octomap``."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_occupancy_maps(register):
    """Register the semantic voxel map and the OctoMap (pyoctomap) reference map."""
    register("octosplat.occupancy.semantic_voxels:SemanticVoxelMap", name="semantic_voxels")
    register("octosplat.occupancy.octomap_map:OctoMapOccupancy", name="octomap")
