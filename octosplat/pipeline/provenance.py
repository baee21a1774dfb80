"""Where a number came from: the code, the config and the machine that produced a run or a bench.

Written into every ``metrics.json`` and ``bench.json`` as ``provenance``. Reads only; a value it
cannot find (no git checkout, no /proc) is None, never an error.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

SOURCE_ROOT = Path(__file__).resolve().parents[2]
"""The folder above the ``octosplat`` package (a git checkout when installed editable)."""


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(
            ["git", "-C", str(SOURCE_ROOT), *args], capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def cpu_model() -> str | None:
    """The CPU's model name (Linux /proc/cpuinfo, else the platform's processor string)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def config_hash(config: Any) -> str | None:
    """First 16 hex digits of the SHA-256 of the resolved config (as YAML), or None."""
    if config is None:
        return None
    import yaml

    from octosplat.config import dump_config

    text = yaml.safe_dump(dump_config(config), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def section_hashes(config: Any) -> dict[str, str] | None:
    """First 16 hex digits of the SHA-256 of each top-level section of the resolved config."""
    if config is None:
        return None
    import yaml

    from octosplat.config import dump_config

    return {
        k: hashlib.sha256(yaml.safe_dump(v, sort_keys=True).encode()).hexdigest()[:16]
        for k, v in dump_config(config).items()
    }


def provenance(config: Any = None) -> dict[str, Any]:
    """``commit``, ``dirty``, ``config_hash``, ``section_hashes``, ``cpu``, ``cpu_count``,
    ``threads``, ``python``, ``torch``, ``device`` and ``created`` (UTC, ISO 8601) of this process."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    threads = device = torch_version = None
    try:
        import torch

        threads, torch_version = torch.get_num_threads(), torch.__version__
        device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"
    except ImportError:
        pass
    return {
        "commit": commit,
        "dirty": None if status is None else bool(status),
        "config_hash": config_hash(config),
        "section_hashes": section_hashes(config),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "threads": threads,
        "python": platform.python_version(),
        "torch": torch_version,
        "device": device,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
