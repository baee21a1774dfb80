"""2DGS surfel backbone for OctoSplat."""
