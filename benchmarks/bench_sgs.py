"""Benchmark: SGS mapping time per viewpoint, Gaussian count and peak memory over a simulated row.

Each configuration maps the same viewpoints of one simulated greenhouse row (640x480 frames,
mapped at 320x240; depth noise from the simulator and the paper's object-level segmentation
noise, P = 0.7) in its own process, so its peak RSS is its own. One viewpoint is
``add_frame`` (initialise new Gaussians) + ``optimize(60)``; frame rendering is not timed.

Prints, per configuration: the median / mean / 90th percentile wall seconds per viewpoint (and
the median process CPU seconds, which on a shared machine tracks the work better), the
Gaussians at the end of the row, the peak RSS and the RSS growth during mapping, and the ratio
of the median to the paper's figure (SGS-SLAM (Ours) 2.37 s/viewpoint on a Jetson AGX Orin GPU at
400x400; vanilla 4.52 s) and to the 2.4 s target.

    python benchmarks/bench_sgs.py                       # vanilla, robust mapping, RM + pruning
    python benchmarks/bench_sgs.py --viewpoints 24 --configs ours --threads 1
    python benchmarks/bench_sgs.py --json out.json

Viewpoints: fruit-aimed poses 0.3-0.5 m from the row's fruit clusters on both sides (the
simulator's pose sampler with a seed of its own, never the held-out evaluation seed), ordered
side by side and along the row as the robot drives it. If the simulator is not installed the toy
scene of ``octosplat.splat.toy_scene`` is used instead (and said so).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from typing import Any

import numpy as np

PAPER_SECONDS = {"vanilla": 4.52, "ours": 2.37}
TARGET_SECONDS = 2.4
VIEWPOINT_SEED = 1000

CONFIGS: dict[str, dict[str, Any]] = {
    "vanilla": {"mixins": []},
    "robust": {"mixins": ["robust_mapping"]},
    "ours": {"mixins": ["robust_mapping", "background_pruning"]},
    "ours_authors_lr": {
        "mixins": ["robust_mapping", "background_pruning"],
        "lr": {"means": 1e-5, "opacities": 0.01, "scales": 0.009, "semantics": 0.02},
    },
    "ours_authors": {  # their learning rates and their opacity pruning (0.4 at the last iteration)
        "mixins": ["robust_mapping", "background_pruning"],
        "lr": {"means": 1e-5, "opacities": 0.01, "scales": 0.009, "semantics": 0.02},
        "pruning": {"start_after": 1, "every": 59, "stop_after": 20000, "min_opacity": 0.4},
    },
}


FORWARDED = ("viewpoints", "iterations", "width", "height", "downscale", "row", "replica", "seed", "threads")


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _frames(args: argparse.Namespace):
    """The benchmark's viewpoints as frames segmented with the paper's noise model."""
    try:
        from octosplat.plugins import get_registry
        from octosplat.sim.noise import object_label_noise
        from octosplat.sim.scenes import default_intrinsics

        cls = get_registry().get("scene", "greenhouse")
    except Exception as e:  # the simulator is optional for this benchmark
        print(f"# simulator unavailable ({e}); using the toy scene", file=sys.stderr)
        from octosplat.splat.toy_scene import toy_frames

        yield from toy_frames(args.viewpoints, args.width, args.height, depth_noise=0.01, p_correct=0.7)
        return
    scene = cls(cls.Config(row=args.row, replica=args.replica, seed=args.seed))
    intrinsics = default_intrinsics(args.width, args.height)
    poses = scene.novel_view_poses(args.viewpoints, seed=VIEWPOINT_SEED)
    poses.sort(key=lambda T: (T[1, 3] > 0, T[0, 3] if T[1, 3] <= 0 else -T[0, 3]))
    for T in poses:
        frame = scene.observe(intrinsics, T)
        gt = frame.ground_truth
        labels, conf = object_label_noise(gt.labels, gt.instances, 0.7, args.seed, frame.frame_id)
        yield frame.with_segmentation(labels, conf)


def worker(args: argparse.Namespace) -> dict[str, Any]:
    """Map the row with one configuration; returns the measurements."""
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from octosplat.core.interfaces import BuildContext
    from octosplat.plugins import get_registry
    from octosplat.splat.rasterizer import available_backends

    cls = get_registry().get("backbone", "sgs")
    config = cls.Config(iterations=args.iterations, downscale=args.downscale, **CONFIGS[args.worker])
    backbone = cls(config, BuildContext(seed=args.seed))
    frames = list(_frames(args))
    rss_before = _rss_mb()
    seconds, cpu_seconds, adds, counts = [], [], [], []
    for frame in frames:
        c0 = time.process_time()
        t0 = time.perf_counter()
        added = backbone.add_frame(frame)
        t1 = time.perf_counter()
        backbone.optimize(args.iterations)
        t2 = time.perf_counter()
        cpu_seconds.append(time.process_time() - c0)
        seconds.append(t2 - t0)
        adds.append(t1 - t0)
        counts.append(backbone.num_gaussians)
        if args.verbose:
            print(
                f"# {args.worker} vp {len(seconds)}: +{added} -> {backbone.num_gaussians} "
                f"in {t2 - t0:.2f} s (add {t1 - t0:.2f} s)",
                file=sys.stderr,
            )
    return {
        "config": args.worker,
        "backend": available_backends()[0],
        "threads": torch.get_num_threads(),
        "viewpoints": len(seconds),
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "add_seconds": adds,
        "gaussians": counts,
        "stats": dict(vars(backbone.stats)),
        "map_mb": {k: v / 2**20 for k, v in backbone.memory_bytes().items()},
        "peak_rss_mb": _peak_rss_mb(),
        "rss_before_mb": rss_before,
    }


def _summary(r: dict[str, Any]) -> str:
    s = np.asarray(r["seconds"])
    med = float(np.median(s))
    cpu = float(np.median(r["cpu_seconds"]))
    paper = PAPER_SECONDS["vanilla" if r["config"] == "vanilla" else "ours"]
    return (
        f"{r['config']:<16} {r['viewpoints']:>3} vp  median {med:6.2f} s (cpu {cpu:6.2f} s)  "
        f"mean {s.mean():6.2f}  "
        f"p90 {np.percentile(s, 90):6.2f}  add {np.median(r['add_seconds']):5.2f}  "
        f"gaussians {r['gaussians'][-1] / 1e6:6.3f} M  peak RSS {r['peak_rss_mb']:7.0f} MB "
        f"(+{r['peak_rss_mb'] - r['rss_before_mb']:5.0f} mapping; map {sum(r['map_mb'].values()):5.0f} MB)  "
        f"x paper {med / paper:5.2f}  x target {med / TARGET_SECONDS:5.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", default="vanilla,robust,ours", help=f"comma-separated of {sorted(CONFIGS)}")
    p.add_argument(
        "--viewpoints", type=int, default=72, help="viewpoints in the row (paper: 6 waypoints x 12)"
    )
    p.add_argument("--iterations", type=int, default=60, help="K_mapping")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--downscale", type=int, default=2)
    p.add_argument("--row", type=int, default=1)
    p.add_argument("--replica", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch/OpenMP threads (0: torch's default)")
    p.add_argument("--json", help="write all measurements to this file")
    p.add_argument("--verbose", action="store_true", help="print every viewpoint")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    results = []
    for name in args.configs.split(","):
        if name not in CONFIGS:
            p.error(f"unknown config {name!r}; known: {sorted(CONFIGS)}")
        env = dict(os.environ)
        if args.threads:
            env["OMP_NUM_THREADS"] = str(args.threads)
        forward = [f"--{k}={getattr(args, k)}" for k in FORWARDED] + (["--verbose"] if args.verbose else [])
        cmd = [sys.executable, __file__, "--worker", name, *forward]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True)
        sys.stderr.write(out.stderr)
        if out.returncode != 0:
            print(f"{name:<16} FAILED (exit {out.returncode}); see the error above", flush=True)
            continue
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(_summary(results[-1]), flush=True)
    if not results:
        return 1
    if len(results) > 1 and results[0]["config"] == "vanilla":
        base = results[0]
        for r in results[1:]:
            speed = np.median(r["seconds"]) / np.median(base["seconds"])
            print(
                f"{r['config']:<16} vs vanilla: time x{speed:.2f}, "
                f"gaussians x{r['gaussians'][-1] / max(base['gaussians'][-1], 1):.2f}, "
                f"peak RSS x{r['peak_rss_mb'] / base['peak_rss_mb']:.2f}"
            )
    print(
        f"# backend {results[0]['backend']}, {results[0]['threads']} threads, {os.cpu_count()} CPUs; "
        f"load average {os.getloadavg()[0]:.1f} (timings on a shared machine are noisy)"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
