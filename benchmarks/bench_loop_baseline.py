"""Full-loop time per viewpoint: the hybrid loop against the paper's 0.01 m semantic OctoMap baseline.

Run: ``nice -n 10 python benchmarks/bench_loop_baseline.py [--waypoints 0 1] [--viewpoints 1]
[--configs configs] [--set KEY=VALUE ...] [--json out.json]``.

Three active loops run one after the other in this process, on the same scene and the same
mission (``mission.waypoints`` and ``mission.viewpoints_per_waypoint`` set alike on all three):

* ``hybrid``: ``bench.yaml`` (semantic_voxels at 0.05 m for planning, SGS with robust mapping and
  background pruning for the reconstruction);
* ``octomap_plugin_0.01m``: ``bench_octomap_plugin_0.01.yaml``, the paper's baseline: a semantic
  OctoMap at 0.01 m on OctoMap itself (the ``octomap`` map), no splats;
* ``octomap_0.01m``: ``bench_octomap_0.01.yaml``, the same baseline on our ``semantic_voxels``
  kernel (several times faster than OctoMap), reported without a target.

The names are the bench's (``octosplat bench``, its report's runtime table).

Per viewpoint: the wall time of each phase (the columns of timings.csv; ``mapping`` is the wall
time of the parallel occupancy and splat updates, ``total`` the viewpoint's) and the process CPU
time (every thread) of the loop steps that produced it. Medians over viewpoints are printed, means
beside them (a median leaves out the viewpoints that planned when fewer than half do; the mean is
the mission's cost per viewpoint); with ``--viewpoints 1`` every viewpoint starts with a planning
step. Target: the hybrid loop's median CPU seconds per viewpoint at most 1.0x the 0.01 m OctoMap
loop's. On a shared machine wall time is noisy; CPU time per viewpoint is the figure to trust.
Compiled kernels are built (or loaded from the cache) before anything is timed; no checkpoints,
outputs or evaluation.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_timing import build_kernels, mean, median, number, ratio, run_header, timed_viewpoints  # noqa: E402

TARGET = 1.0
"""Most the hybrid loop may take per viewpoint, as a multiple of the 0.01 m OctoMap loop's."""

LOOPS = (
    ("hybrid", "bench.yaml"),
    ("octomap_plugin_0.01m", "bench_octomap_plugin_0.01.yaml"),
    ("octomap_0.01m", "bench_octomap_0.01.yaml"),
)
"""(name, config file in the config folder) of the loops compared, in the order they run."""

PHASES = ("segmentation", "occupancy_mapping", "splat_mapping", "mapping", "planning", "execution", "total")
"""The per-phase wall times of a timings.csv row (``<phase>_s``)."""


@dataclass
class LoopTimes:
    """Per-viewpoint times of one loop.

    Attributes:
        name: the loop (a name of :data:`LOOPS`).
        config: the config file it ran.
        wall: [V] wall seconds of the loop steps that produced each viewpoint.
        cpu: [V] process CPU seconds (all threads) of the same steps.
        phases: per phase, [V] wall seconds from the timings row.
        occupancy: the occupancy map's type and resolution.
    """

    name: str
    config: str
    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    phases: dict[str, list[float]] = field(default_factory=dict)
    occupancy: str = ""

    @property
    def viewpoints(self) -> int:
        """Viewpoints measured."""
        return len(self.cpu)


def loop_overrides(waypoints: list[int] | None, viewpoints: int, extra: list[str]) -> list[str]:
    """``--set`` values every loop gets: the mission, no progress bar, then the caller's."""
    out = [f"mission.viewpoints_per_waypoint={viewpoints}", "output.progress=false"]
    if waypoints is not None:
        out.append(f"mission.waypoints=[{','.join(str(int(w)) for w in waypoints)}]")
    return out + list(extra)


def load_loop_configs(configs: Path, overrides: list[str]) -> list[tuple[str, str, Any]]:
    """(name, file, validated config) of each loop of :data:`LOOPS` with ``overrides`` applied."""
    from octosplat.config import load_config

    return [(name, file, load_config(configs / file, overrides)) for name, file in LOOPS]


def measure_loop(name: str, file: str, config: Any, out_dir: Path) -> LoopTimes:
    """Run the active loop of ``config`` to the end of its mission, timing each viewpoint."""
    from octosplat.pipeline.build import build_components
    from octosplat.pipeline.loop import ActiveLoop

    occ = config.occupancy
    times = LoopTimes(name, file, occupancy=f"{occ.type} {occ.resolution:g} m")
    times.phases = {p: [] for p in PHASES}
    loop = ActiveLoop(config, build_components(config, out_dir))
    try:
        for viewpoint in timed_viewpoints(loop):
            times.wall.append(viewpoint.wall)
            times.cpu.append(viewpoint.cpu)
            for p in PHASES:
                times.phases[p].append(float(viewpoint.timings.get(f"{p}_s", 0.0)))
    finally:
        loop.close()
    return times


def summary(times: LoopTimes) -> dict[str, Any]:
    """Medians and means per viewpoint: wall, cpu and each phase's wall."""
    out: dict[str, Any] = {
        "config": times.config,
        "occupancy": times.occupancy,
        "viewpoints": times.viewpoints,
        "wall": {"median": median(times.wall), "mean": mean(times.wall)},
        "cpu": {"median": median(times.cpu), "mean": mean(times.cpu)},
        "phases": {p: {"median": median(v), "mean": mean(v)} for p, v in times.phases.items()},
    }
    return out


def comparisons(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The hybrid loop's time per viewpoint as a multiple of each baseline's (cpu and wall, median
    and mean); against the OctoMap loop with the target's verdict on the median CPU ratio."""
    out: dict[str, dict[str, Any]] = {}
    hybrid = results.get("hybrid")
    for base in ("octomap_plugin_0.01m", "octomap_0.01m"):
        other = results.get(base)
        if hybrid is None or other is None:
            continue
        entry: dict[str, Any] = {
            f"{k}_{s}": ratio(hybrid[k][s], other[k][s]) for k in ("cpu", "wall") for s in ("median", "mean")
        }
        if base == "octomap_plugin_0.01m":
            r = entry["cpu_median"]
            entry["target"] = TARGET
            entry["met"] = None if r is None else r <= TARGET
        out[base] = entry
    return out


def report(results: dict[str, dict[str, Any]], compared: dict[str, dict[str, Any]]) -> str:
    """The printed tables: per loop the seconds per viewpoint (cpu, wall), each phase's wall
    seconds per viewpoint, then the ratios."""
    lines = [
        "seconds per viewpoint, median (mean)",
        f"{'loop':<22} {'occupancy':<24} {'vps':>3} {'cpu':>17} {'wall':>17}",
    ]
    for name, r in results.items():
        cpu = f"{number(r['cpu']['median'])} ({number(r['cpu']['mean'])})"
        wall = f"{number(r['wall']['median'])} ({number(r['wall']['mean'])})"
        lines.append(f"{name:<22} {r['occupancy']:<24} {r['viewpoints']:>3} {cpu:>17} {wall:>17}")
    lines += [
        "wall seconds per viewpoint by phase, median / mean",
        f"{'loop':<22} " + " ".join(f"{p:>17}" for p in PHASES),
    ]
    for name, r in results.items():
        cells = [
            f"{number(r['phases'][p]['median'], '.2f')} / {number(r['phases'][p]['mean'], '.2f')}"
            for p in PHASES
        ]
        lines.append(f"{name:<22} " + " ".join(f"{c:>17}" for c in cells))
    for base, c in compared.items():
        head = f"hybrid / {base}:"
        line = (
            f"{head:<36} cpu {number(c['cpu_median'], '.2f')}x (mean {number(c['cpu_mean'], '.2f')}x), "
            f"wall {number(c['wall_median'], '.2f')}x (mean {number(c['wall_mean'], '.2f')}x)"
        )
        if "target" in c:
            verdict = {True: "met", False: "not met", None: "not measured"}[c["met"]]
            line += f"; target <= {c['target']:.1f}x on median cpu: {verdict}"
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the three loops and print their times per viewpoint and the ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--waypoints", type=int, nargs="+", default=[0], help="base waypoint indices (default: 0)"
    )
    ap.add_argument("--viewpoints", type=int, default=1, help="viewpoints per waypoint (default: 1)")
    ap.add_argument("--configs", type=Path, default=ROOT / "configs", help="folder of the bench configs")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--only", nargs="+", choices=[n for n, _ in LOOPS], help="run only these loops")
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    args = ap.parse_args(argv)
    if args.viewpoints < 1:
        ap.error(f"--viewpoints must be >= 1, got {args.viewpoints}")
    overrides = loop_overrides(args.waypoints, args.viewpoints, args.overrides)
    loops = load_loop_configs(args.configs, overrides)
    if args.only:
        loops = [x for x in loops if x[0] in args.only]
    build_kernels()
    print(run_header(argv))
    print(
        f"mission: waypoints {args.waypoints}, {args.viewpoints} viewpoint(s) each; --set {overrides}",
        flush=True,
    )
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_loop_") as tmp:
        for name, file, config in loops:
            t0 = time.perf_counter()
            results[name] = summary(measure_loop(name, file, config, Path(tmp) / name))
            print(
                f"  {name}: {results[name]['viewpoints']} viewpoints in {time.perf_counter() - t0:.0f} s",
                flush=True,
            )
    compared = comparisons(results)
    print(report(results, compared))
    if args.json:
        args.json.write_text(json.dumps({"loops": results, "comparisons": compared}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
