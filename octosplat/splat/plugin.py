"""Registers the splat components of the core distribution: the backbone mixins.

They are registered by name and import path, so listing plugins imports no torch.
"""

from octosplat import hookimpl


@hookimpl
def octosplat_register_mixins(register):
    """Register ``robust_mapping`` and ``background_pruning``."""
    register("octosplat.splat.mixins:RobustMapping", name="robust_mapping")
    register("octosplat.splat.mixins:BackgroundPruning", name="background_pruning")
