"""Entry point of the sgs plugin: registers its components with OctoSplat.

The backbone is registered by name and import path; torch is imported only when a config or a
run needs the backbone.
"""

from octosplat import hookimpl


@hookimpl
def octosplat_register_backbones(register):
    """Register the ``sgs`` backbone."""
    register("octosplat_sgs.backbone:SGSBackbone", name="sgs")
