"""Entry point of the sgs plugin: registers its components with OctoSplat."""
