"""Entry point of the surfel2d plugin: registers its components with OctoSplat."""
