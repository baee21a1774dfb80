"""Registers the gain metrics of the core distribution: ``uvc`` and ``osamcep``."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_gains(register):
    """Register the exploration (UVC) and exploitation (OSAMCEP) gains."""
    from octosplat.gains.osamcep import OSAMCEP
    from octosplat.gains.uvc import UVC

    register(UVC)
    register(OSAMCEP)
