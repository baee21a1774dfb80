"""Information gains of candidate viewpoints: ``uvc`` (exploration) and ``osamcep`` (exploitation).

The public names are imported on first access, so loading the plugin entry point
(``octosplat.gains.plugin``) imports no gain module.
"""

import importlib
from typing import Any

_EXPORTS = {
    "OSAMCEP": "octosplat.gains.osamcep",
    "OSAMCEPConfig": "octosplat.gains.osamcep",
    "UVC": "octosplat.gains.uvc",
    "UVCConfig": "octosplat.gains.uvc",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
