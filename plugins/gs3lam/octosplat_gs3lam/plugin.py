"""Entry point of the gs3lam plugin: registers its components with OctoSplat.

The backbone is registered by name and import path; torch is imported only when a config or a
run needs the backbone.
"""

from octosplat import hookimpl


@hookimpl
def octosplat_register_backbones(register):
    """Register the ``gs3lam`` backbone."""
    register("octosplat_gs3lam.backbone:GS3LAMBackbone", name="gs3lam")
