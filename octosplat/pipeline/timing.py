"""Per-viewpoint wall time of each phase and peak memory (RSS, and CUDA where present)."""

from __future__ import annotations

import resource
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

PHASES = ("segmentation", "occupancy_mapping", "splat_mapping", "mapping", "planning", "execution")
"""Phases timed per viewpoint; ``mapping`` is the wall time of the (parallel) mapping step."""


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def cuda_peak_mb() -> float | None:
    """Peak CUDA memory allocated by torch in MiB, or None without CUDA."""
    try:
        import torch

        if torch.cuda.is_available():
            return torch.cuda.max_memory_allocated() / (1024.0 * 1024.0)
    except Exception:  # torch absent or CUDA driver trouble: no CUDA figure
        return None
    return None


@dataclass
class ViewpointTiming:
    """Wall time per phase (seconds) and memory after one viewpoint (``crop_row``: the crop row of a
    mission over rows, else None)."""

    index: int
    waypoint: int
    seconds: dict[str, float] = field(default_factory=dict)
    num_gaussians: int = 0
    rss_mb: float = 0.0
    cuda_mb: float | None = None
    crop_row: int | None = None

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Add the wall time of the ``with`` block to phase ``name``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    @property
    def total(self) -> float:
        """Wall time of the viewpoint: everything but the sub-phases of the parallel mapping."""
        return sum(v for k, v in self.seconds.items() if k not in ("occupancy_mapping", "splat_mapping"))

    def row(self) -> dict[str, float | int | None]:
        """A flat row for timings.csv."""
        out: dict[str, float | int | None] = {"viewpoint": self.index, "waypoint": self.waypoint}
        if self.crop_row is not None:
            out["row"] = self.crop_row
        for p in PHASES:
            out[f"{p}_s"] = round(self.seconds.get(p, 0.0), 6)
        out["total_s"] = round(self.total, 6)
        out["num_gaussians"] = self.num_gaussians
        out["rss_mb"] = round(self.rss_mb, 1)
        out["cuda_peak_mb"] = None if self.cuda_mb is None else round(self.cuda_mb, 1)
        return out


def summarize(rows: list[dict]) -> dict[str, float]:
    """Mean seconds per viewpoint for every phase and the total (the ``seconds_per_viewpoint`` metric)."""
    if not rows:
        return {p: 0.0 for p in PHASES} | {"total": 0.0}
    keys = [p for p in PHASES] + ["total"]
    return {k: sum(float(r[f"{k}_s"]) for r in rows) / len(rows) for k in keys}
