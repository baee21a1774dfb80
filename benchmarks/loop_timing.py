"""Timing an active loop viewpoint by viewpoint, for the full-loop benchmarks.

``bench_loop_baseline.py`` and ``bench_scale.py`` time the loop steps that produce each viewpoint
(wall and process CPU seconds) after the compiled kernels are built, print the same machine header
and summarise with the same median, mean and ratio. Nothing here configures or builds a loop.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any


def build_kernels() -> None:
    """Build or load every compiled kernel, so that no build is timed."""
    from octosplat.core import native

    for build in native.registered_kernels().values():
        try:
            build()
        except RuntimeError:
            pass  # that part falls back to its Python reference, as a run would


@dataclass(frozen=True)
class ViewpointTime:
    """The loop steps that produced one viewpoint.

    Attributes:
        wall: wall seconds of those steps.
        cpu: process CPU seconds (every thread) of the same steps.
        timings: the viewpoint's row of the loop's timings (``<phase>_s`` wall seconds, ``row``).
        row: the row the robot mapped when the last of those steps began (None outside a mission
            over rows).
    """

    wall: float
    cpu: float
    timings: dict[str, Any]
    row: int | None


def timed_viewpoints(loop: Any) -> Iterator[ViewpointTime]:
    """Step the ``ActiveLoop`` ``loop`` to the end of its mission, yielding each viewpoint's times
    as it is taken; only ``loop.step()`` is timed. Closing the loop is the caller's."""
    wall = cpu = 0.0
    while True:
        before = loop.state.viewpoints
        row = loop.current_row
        t, c = time.perf_counter(), time.process_time()
        going = loop.step()
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
        if loop.state.viewpoints > before:
            yield ViewpointTime(wall, cpu, loop.state.timings[-1], row)
            wall = cpu = 0.0
        if not going:
            break


def run_header(argv: list[str] | None) -> str:
    """Two lines: the machine (architecture, cores, load average, nice) and the command run."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = (
        f"machine: {platform.machine()}, {os.cpu_count()} cores, load average {load:.1f}, nice {os.nice(0)}"
    )
    command = "command: " + " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])
    return machine + "\n" + command


def median(values: list[float]) -> float | None:
    """Median, or None for no values."""
    return float(statistics.median(values)) if values else None


def mean(values: list[float]) -> float | None:
    """Mean, or None for no values."""
    return float(statistics.fmean(values)) if values else None


def ratio(a: float | None, b: float | None) -> float | None:
    """``a / b``, or None when either is missing or ``b`` is not positive."""
    return None if a is None or b is None or b <= 0 else a / b


def number(v: float | None, fmt: str = "7.2f") -> str:
    """``v`` formatted with ``fmt``, or a dash as wide as a formatted 0.0 when it is None."""
    return "-".rjust(len(format(0.0, fmt))) if v is None else format(v, fmt)
