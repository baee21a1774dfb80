"""Entry point of the surfel2d plugin: registers its components with OctoSplat.

The backbone is registered by name and import path; torch is imported only when a config or a
run needs the backbone.
"""

from octosplat import hookimpl


@hookimpl
def octosplat_register_backbones(register):
    """Register the ``surfel2d`` backbone."""
    register("octosplat_surfel2d.backbone:SurfelBackbone", name="surfel2d")
