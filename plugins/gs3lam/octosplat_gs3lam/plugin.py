"""Entry point of the gs3lam plugin: registers its components with OctoSplat."""
