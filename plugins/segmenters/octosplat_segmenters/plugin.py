"""Entry point of the segmenters plugin: registers its components with OctoSplat."""
