"""Entry point of the sgs plugin: registers its components with OctoSplat."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_backbones(register):
    from octosplat_sgs.backbone import SGSBackbone

    register(SGSBackbone)
