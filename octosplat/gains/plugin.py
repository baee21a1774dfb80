"""Registers the gain metrics of the core distribution: ``uvc`` and ``osamcep``."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_gains(register):
    """Register the exploration (UVC) and exploitation (OSAMCEP) gains."""
    register("octosplat.gains.uvc:UVC", name="uvc")
    register("octosplat.gains.osamcep:OSAMCEP", name="osamcep")
