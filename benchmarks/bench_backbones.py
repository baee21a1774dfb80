"""Benchmark: every registered splatting backbone side by side on the same synthetic scene.

Each backbone is built from the plugin registry exactly as the pipeline builds it. Two measures:

* **per mapping iteration** (``optimize(1)``: render, loss terms, backward, Adam step) at
  320x240 with 20k and 100k primitives. Every backbone gets the same primitives: its own
  ``initial_rows`` at the same N pixels of one toy-scene keyframe (drawn with replacement, the
  centres jittered by the same 1 mm noise), pruning off, no mixins. The backbones take turns
  within every repeat, so a change of machine load falls on all of them alike; medians of
  ``--repeats`` after ``--warmup`` iterations of the wall and the process CPU milliseconds, and
  each backbone's ratio to SGS (target: <= 2x);
* **seconds per viewpoint** with both mixins (``robust_mapping``, ``background_pruning``):
  ``add_frame`` + ``optimize(K)`` for ``--viewpoints`` toy-scene viewpoints (640x480 frames
  mapped at 320x240, depth noise 1 cm at 1 m, object-level label noise P = 0.7), the backbones
  again taking turns per viewpoint; medians over the viewpoints (and the process CPU seconds,
  which on a shared machine track the work better than wall time).

    python benchmarks/bench_backbones.py                      # every registered backbone
    python benchmarks/bench_backbones.py --backbones sgs,gs3lam --sizes 20000 --repeats 9
    python benchmarks/bench_backbones.py --viewpoints 0 --json out.json   # iterations only
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

import numpy as np
import torch

from octosplat.core.interfaces import BuildContext
from octosplat.plugins import get_registry
from octosplat.splat.backbone import GaussianBackbone
from octosplat.splat.conformance import NO_PRUNING
from octosplat.splat.rasterizer import available_backends
from octosplat.splat.toy_scene import toy_frames

BASELINE = "sgs"
TARGET_RATIO = 2.0
MIXINS = ["robust_mapping", "background_pruning"]
JITTER_M = 1e-3


def build(name: str, seed: int, **overrides: Any) -> GaussianBackbone:
    """Backbone ``name`` from the registry with its default config and ``overrides``."""
    cls = get_registry().get("backbone", name)
    return cls(cls.Config(**overrides), BuildContext(seed=seed))


def with_primitives(name: str, n: int, width: int, height: int, seed: int) -> GaussianBackbone:
    """Backbone ``name`` holding ``n`` Gaussians started from one toy keyframe at width x height.

    The pixels and the jitter of the centres depend on ``seed`` only, so every backbone gets the
    same primitives (each in its own parametrisation).
    """
    frame = toy_frames(1, width, height, seed=seed)[0]
    backbone = build(name, seed, downscale=1, pruning=NO_PRUNING, mixins=[])
    backbone.add_frame(frame)
    keyframe = backbone.keyframes[0]
    valid = torch.nonzero(keyframe.depth > 0)
    rng = np.random.default_rng(seed)
    pixels = valid[torch.from_numpy(rng.integers(len(valid), size=n))]
    with torch.no_grad():
        rows = backbone.initial_rows(keyframe, pixels)
        jitter = torch.from_numpy(rng.normal(0.0, JITTER_M, (n, 3)).astype(np.float32))
        rows["means"] = rows["means"] + jitter.to(rows["means"])
        store = backbone.store
        store.remove(torch.ones(len(store), dtype=torch.bool, device=store.device))
        store.add(rows)
    if backbone.num_gaussians != n:
        raise RuntimeError(f"{name}: {backbone.num_gaussians} Gaussians, wanted {n}")
    return backbone


def time_iterations(names: list[str], n: int, args: argparse.Namespace) -> dict[str, dict[str, list[float]]]:
    """Wall and process-CPU milliseconds of each ``optimize(1)`` per backbone, taking turns, after
    the warm-up."""
    backbones = {name: with_primitives(name, n, args.width, args.height, args.seed) for name in names}
    for backbone in backbones.values():
        backbone.optimize(args.warmup)
    out: dict[str, dict[str, list[float]]] = {name: {"ms": [], "cpu_ms": []} for name in names}
    for _ in range(args.repeats):
        for name, backbone in backbones.items():
            c0, t0 = time.process_time(), time.perf_counter()
            stats = backbone.optimize(1)
            out[name]["ms"].append((time.perf_counter() - t0) * 1e3)
            out[name]["cpu_ms"].append((time.process_time() - c0) * 1e3)
            if stats["iterations"] != 1 or backbone.num_gaussians != n:
                raise RuntimeError(f"{name}: step skipped or Gaussians changed ({stats})")
    return out


def time_viewpoints(names: list[str], args: argparse.Namespace) -> dict[str, dict[str, list[float]]]:
    """Wall and CPU seconds per viewpoint (add_frame + optimize(K)) per backbone, both mixins."""
    frames = toy_frames(
        args.viewpoints, 2 * args.width, 2 * args.height, seed=args.seed, depth_noise=0.01, p_correct=0.7
    )
    backbones = {
        name: build(name, args.seed, iterations=args.iterations, downscale=2, mixins=MIXINS) for name in names
    }
    out: dict[str, dict[str, list[float]]] = {
        name: {"seconds": [], "cpu_seconds": [], "gaussians": []} for name in names
    }
    for frame in frames:
        for name, backbone in backbones.items():
            c0, t0 = time.process_time(), time.perf_counter()
            backbone.add_frame(frame)
            backbone.optimize(args.iterations)
            out[name]["seconds"].append(time.perf_counter() - t0)
            out[name]["cpu_seconds"].append(time.process_time() - c0)
            out[name]["gaussians"].append(backbone.num_gaussians)
    return out


def _ratio(value: float, base: float | None) -> str:
    if not base:
        return "   -  "
    r = value / base
    return f"{r:5.2f}x{' (> target)' if r > TARGET_RATIO else ''}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backbones", help="comma-separated registry names (default: every registered backbone)")
    p.add_argument("--sizes", type=int, nargs="+", default=[20_000, 100_000], help="primitive counts")
    p.add_argument("--width", type=int, default=320, help="mapping width (viewpoint frames are twice it)")
    p.add_argument("--height", type=int, default=240, help="mapping height")
    p.add_argument("--repeats", type=int, default=7, help="timed iterations per backbone and size")
    p.add_argument("--warmup", type=int, default=2, help="untimed iterations first (kernel builds)")
    p.add_argument("--viewpoints", type=int, default=4, help="viewpoints mapped per backbone (0: skip)")
    p.add_argument("--iterations", type=int, default=60, help="K_mapping per viewpoint")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--json", help="write every measurement to this file")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    registered = get_registry().names("backbone")
    names = args.backbones.split(",") if args.backbones else registered
    unknown = [n for n in names if n not in registered]
    if unknown:
        p.error(f"unknown backbone(s) {unknown}; registered: {registered}")
    if BASELINE in names:  # the baseline first, so its row heads every table
        names = [BASELINE] + [n for n in names if n != BASELINE]
    result: dict[str, Any] = {"backbones": names, "iterations": {}, "viewpoints": {}}
    print(f"{args.width}x{args.height}, ms per mapping iteration, medians of {args.repeats} (no mixins)")
    print(f"{'N':>8} {'backbone':<12} {'wall ms':>9} {'min ms':>8} {'cpu ms':>8}  vs {BASELINE} (wall, cpu)")
    for n in args.sizes:
        timings = time_iterations(names, n, args)
        result["iterations"][str(n)] = timings
        med = {k: {m: statistics.median(v) for m, v in t.items()} for k, t in timings.items()}
        base = med.get(BASELINE, {})
        for name, t in timings.items():
            wall, cpu = med[name]["ms"], med[name]["cpu_ms"]
            print(
                f"{n:>8} {name:<12} {wall:9.1f} {min(t['ms']):8.1f} {cpu:8.1f}  "
                f"{_ratio(wall, base.get('ms'))}, {_ratio(cpu, base.get('cpu_ms'))}",
                flush=True,
            )
    if args.viewpoints > 0:
        print(
            f"seconds per viewpoint, {args.viewpoints} viewpoints, {2 * args.width}x{2 * args.height} mapped "
            f"at {args.width}x{args.height}, K = {args.iterations}, mixins {MIXINS} (medians)"
        )
        print(f"{'backbone':<12} {'wall s':>8} {'cpu s':>8} {'gaussians':>10}  vs {BASELINE} (wall, cpu)")
        vps = time_viewpoints(names, args)
        result["viewpoints"] = vps
        med = {k: {m: statistics.median(v[m]) for m in ("seconds", "cpu_seconds")} for k, v in vps.items()}
        base = med.get(BASELINE, {})
        for name, v in vps.items():
            wall, cpu = med[name]["seconds"], med[name]["cpu_seconds"]
            print(
                f"{name:<12} {wall:8.2f} {cpu:8.2f} {v['gaussians'][-1]:10d}  "
                f"{_ratio(wall, base.get('seconds'))}, {_ratio(cpu, base.get('cpu_seconds'))}"
            )
    load = os.getloadavg()[0]
    result.update(
        backend=available_backends()[0], threads=torch.get_num_threads(), cpus=os.cpu_count(), load=load
    )
    print(
        f"# backend {result['backend']}, {result['threads']} torch threads, {result['cpus']} CPUs; "
        f"load average {load:.1f} (timings on a shared machine are noisy)"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), **result}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
