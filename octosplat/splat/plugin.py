"""Registers the splat components of the core distribution: the backbone mixins."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_mixins(register):
    from octosplat.splat.mixins import BackgroundPruning, RobustMapping

    register(RobustMapping)
    register(BackgroundPruning)
