"""A whole greenhouse in one mission: time per viewpoint and peak memory against the rows mapped.

Run: ``nice -n 10 python benchmarks/bench_scale.py [--rows 1 2 4 6] [--waypoints 0 1 2 3 4 5]
[--viewpoints 1] [--size 160 120] [--iterations 10] [--set KEY=VALUE ...] [--json out.json]``.

Each count N of ``--rows`` runs in a process of its own (peak RSS is per process): the mission of
``configs/greenhouse_6rows.yaml`` over its first N rows (``mission.rows``), in the same world of
all six rows (so the scene is the same size for every N), with ``--waypoints`` of each row,
``--viewpoints`` per waypoint, a ``--size`` camera and ``--iterations`` mapping iterations; no
checkpoints, no evaluation. Each row's submap is saved and dropped when the robot leaves the row,
as in a run. Per viewpoint: the wall time and the process CPU time (every thread) of the loop
steps that produced it (a row's first viewpoint includes saving the row before it). With one
viewpoint per waypoint (the default) every viewpoint starts with a planning step, so the times
are of one kind and their median is stable. Printed: medians (and means) per N and per row, the
peak RSS of the process, and the ratios against one row: per-viewpoint time at N rows / at 1 row
(target: within 10%, 0.9x to 1.1x, on the median CPU time) and peak RSS at the most rows / at 1
row (target <= 1.1x). On a shared machine wall time is noisy; CPU time per viewpoint is the
figure to trust. Rows differ in their crop (rows 3-4 tall pepper, 5-6 tomato), so the per-row
medians show how much of a difference is the rows' content.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_timing import build_kernels, mean, median, number, ratio, run_header, timed_viewpoints  # noqa: E402

CONFIG = ROOT / "configs" / "greenhouse_6rows.yaml"
ALL_ROWS = (1, 2, 3, 4, 5, 6)

TIME_TARGET = 0.1
"""Most the per-viewpoint time at N rows may differ from one row's, as a fraction of it."""
RSS_TARGET = 1.1
"""Most the peak RSS at the most rows may be, as a multiple of one row's."""


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def overrides(n_rows: int, args: argparse.Namespace) -> list[str]:
    """``--set`` values of the mission over the first ``n_rows`` rows, then the caller's."""
    width, height = args.size
    return [
        f"mission.rows=[{','.join(str(r) for r in ALL_ROWS[:n_rows])}]",
        f"mission.waypoints=[{','.join(str(int(w)) for w in args.waypoints)}]",
        f"mission.viewpoints_per_waypoint={args.viewpoints}",
        f"camera.width={width}",
        f"camera.height={height}",
        f"backbone.iterations={args.iterations}",
        "eval.enabled=false",
        "output.checkpoint=false",
        "output.report=false",
        "output.progress=false",
        *args.overrides,
    ]


def measure(n_rows: int, args: argparse.Namespace) -> dict[str, Any]:
    """Run the mission over the first ``n_rows`` rows in this process; per-viewpoint times, the
    row of each viewpoint, each row's Gaussians and the peak RSS."""
    from octosplat.config import load_config
    from octosplat.pipeline.build import build_components
    from octosplat.pipeline.loop import ActiveLoop

    build_kernels()
    config = load_config(CONFIG, overrides(n_rows, args))
    out: dict[str, Any] = {"rows": n_rows, "wall": [], "cpu": [], "row": [], "gaussians": {}}
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        t0 = time.perf_counter()
        loop = ActiveLoop(config, build_components(config, Path(tmp)))
        out["build_s"] = time.perf_counter() - t0
        out["rss_after_build_mb"] = peak_rss_mb()
        try:
            for viewpoint in timed_viewpoints(loop):
                out["wall"].append(viewpoint.wall)
                out["cpu"].append(viewpoint.cpu)
                out["row"].append(viewpoint.timings.get("row", viewpoint.row))
        finally:
            loop.close()
        for r in loop.rows.rows:
            out["gaussians"][str(r)] = int(loop.submaps.meta(r)["num_gaussians"])
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def run_child(n_rows: int, args: argparse.Namespace) -> dict[str, Any]:
    """:func:`measure` in a fresh process (its own peak RSS); its JSON result."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(n_rows)]
    cmd += ["--waypoints", *map(str, args.waypoints), "--viewpoints", str(args.viewpoints)]
    cmd += ["--size", *map(str, args.size), "--iterations", str(args.iterations)]
    for o in args.overrides:
        cmd += ["--set", o]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{n_rows} rows failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def summary(result: dict[str, Any]) -> dict[str, Any]:
    """Medians per viewpoint over the mission and per row, the peak RSS and the Gaussians."""
    per_row = {}
    for r in sorted(set(result["row"])):
        idx = [i for i, x in enumerate(result["row"]) if x == r]
        per_row[str(r)] = {
            "viewpoints": len(idx),
            "cpu": median([result["cpu"][i] for i in idx]),
            "wall": median([result["wall"][i] for i in idx]),
            "gaussians": result["gaussians"].get(str(r)),
        }
    return {
        "rows": result["rows"],
        "viewpoints": len(result["cpu"]),
        "cpu": median(result["cpu"]),
        "wall": median(result["wall"]),
        "cpu_mean": mean(result["cpu"]),
        "wall_mean": mean(result["wall"]),
        "peak_rss_mb": result["peak_rss_mb"],
        "rss_after_build_mb": result["rss_after_build_mb"],
        "build_s": result["build_s"],
        "per_row": per_row,
    }


def comparisons(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-viewpoint time at N rows / at 1 row (cpu and wall) and peak RSS at the most rows / at
    1 row, each with its target's verdict."""
    one = next((r for r in results if r["rows"] == 1), None)
    if one is None:
        return {}
    time_ratios = {
        str(r["rows"]): {k: ratio(r[k], one[k]) for k in ("cpu", "wall", "cpu_mean", "wall_mean")}
        for r in results
        if r["rows"] != 1
    }
    most = max(results, key=lambda r: r["rows"])
    rss = ratio(most["peak_rss_mb"], one["peak_rss_mb"])
    cpu = [v["cpu"] for v in time_ratios.values() if v["cpu"] is not None]
    return {
        "time": time_ratios,
        "time_target": TIME_TARGET,
        "time_met_cpu": None if not cpu else max(abs(c - 1.0) for c in cpu) <= TIME_TARGET,
        "rss": {"rows": most["rows"], "ratio": rss},
        "rss_target": RSS_TARGET,
        "rss_met": None if rss is None else rss <= RSS_TARGET,
    }


def report(results: list[dict[str, Any]], compared: dict[str, Any]) -> str:
    """The printed tables: per N the medians, peak RSS and per-row medians; then the ratios."""
    lines = [
        "seconds per viewpoint, median (mean); peak RSS of the process; the world holds six rows for every N",
        f"{'rows':>4} {'vps':>4} {'cpu s':>16} {'wall s':>16} {'peak RSS MB':>12} {'RSS after build':>16}"
        "  per row (median): cpu s / wall s / Gaussians",
    ]
    for r in results:
        rows = "  ".join(
            f"{k}: {number(v['cpu'], '.3f')}/{number(v['wall'], '.3f')}/{v['gaussians']}"
            for k, v in r["per_row"].items()
        )
        lines.append(
            f"{r['rows']:>4} {r['viewpoints']:>4} "
            f"{number(r['cpu'], '7.3f')} ({number(r['cpu_mean'], '6.3f')}) "
            f"{number(r['wall'], '7.3f')} ({number(r['wall_mean'], '6.3f')}) "
            f"{r['peak_rss_mb']:>12.1f} {r['rss_after_build_mb']:>16.1f}  {rows}"
        )
    if compared:
        verdict = {True: "met", False: "not met", None: "not measured"}
        for n, v in compared["time"].items():
            lines.append(
                f"time per viewpoint, {n} rows / 1 row: cpu {number(v['cpu'], '.3f')}x "
                f"(mean {number(v['cpu_mean'], '.3f')}x), wall {number(v['wall'], '.3f')}x "
                f"(mean {number(v['wall_mean'], '.3f')}x)"
            )
        lines.append(
            f"target: within {100 * compared['time_target']:.0f}% on median cpu: "
            f"{verdict[compared['time_met_cpu']]}"
        )
        rss = compared["rss"]
        lines.append(
            f"peak RSS, {rss['rows']} rows / 1 row: {number(rss['ratio'], '.3f')}x; "
            f"target <= {compared['rss_target']:.1f}x: {verdict[compared['rss_met']]}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Measure each row count in its own process and print the medians and ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 2, 4, 6], help="row counts (1-6)")
    ap.add_argument(
        "--waypoints", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5], help="waypoints of each row (all six)"
    )
    ap.add_argument("--viewpoints", type=int, default=1, help="viewpoints per waypoint (default: 1)")
    ap.add_argument("--size", type=int, nargs=2, default=[160, 120], metavar=("W", "H"), help="camera")
    ap.add_argument("--iterations", type=int, default=10, help="backbone.iterations (default: 10)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", type=Path, help="also write the results to this file")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    bad = [n for n in args.rows if not 1 <= n <= len(ALL_ROWS)]
    if bad:
        ap.error(f"--rows must be in 1..{len(ALL_ROWS)}, got {bad}")
    if args.viewpoints < 1:
        ap.error(f"--viewpoints must be >= 1, got {args.viewpoints}")
    if args.child is not None:
        print(json.dumps(measure(args.child, args)))
        return 0
    print(run_header(argv))
    print(f"--set {overrides(max(args.rows), args)}", flush=True)
    results = []
    for n in sorted(set(args.rows)):
        t0 = time.perf_counter()
        results.append(summary(run_child(n, args)))
        took = time.perf_counter() - t0
        print(f"  {n} rows: {results[-1]['viewpoints']} viewpoints in {took:.0f} s", flush=True)
    compared = comparisons(results)
    print(report(results, compared))
    if args.json:
        args.json.write_text(json.dumps({"results": results, "comparisons": compared}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
