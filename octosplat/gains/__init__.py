"""Information gains of candidate viewpoints: ``uvc`` (exploration) and ``osamcep`` (exploitation)."""

from octosplat.gains.osamcep import OSAMCEP, OSAMCEPConfig
from octosplat.gains.uvc import UVC, UVCConfig

__all__ = ["OSAMCEP", "OSAMCEPConfig", "UVC", "UVCConfig"]
