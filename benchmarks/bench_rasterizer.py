"""Benchmark of one mapping iteration (render + L1 loss + backward + Adam step) per rasterizer backend.

Gaussians lie on a plant-row-like surface 0.4-1.0 m from the camera (radius depth/f, about 1 px;
opacity 0.5; D = 6 features; isotropic), as in the research notes. Each configuration runs in its
own process so that its peak RSS can be reported. Prints medians over repeats, the
forward/backward/step split, and the ratio of the compiled kernel against the pure-PyTorch
reference at a size where the reference is bearable.

    python benchmarks/bench_rasterizer.py                 # 320x240 with 20k and 100k Gaussians
    python benchmarks/bench_rasterizer.py --configs 640x480:100000 --repeats 11
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

TARGETS_MS = {(320, 240, 20_000): 40.0, (320, 240, 100_000): 120.0}
_ENV = dict(os.environ)


def _iteration_worker(width: int, height: int, n: int, backend: str, repeats: int, warmup: int) -> dict:
    import torch

    from octosplat.splat.rasterizer import rasterize
    from octosplat.splat.rasterizer.testing import plant_row_scene

    scene = plant_row_scene(n, width, height, d=6)
    means = scene["means"].clone().requires_grad_(True)
    log_scales = torch.log(scene["scales"][:, :1]).clone().requires_grad_(True)
    logit_opacities = torch.zeros(n, requires_grad=True)
    features = scene["features"].clone().requires_grad_(True)
    optimizer = torch.optim.Adam(
        [
            {"params": [means], "lr": 1e-4},
            {"params": [log_scales], "lr": 1e-3},
            {"params": [logit_opacities], "lr": 0.05},
            {"params": [features], "lr": 2.5e-3},
        ],
        eps=1e-15,
    )
    camera = {k: scene[k] for k in ("viewmat", "K", "width", "height")}
    with torch.no_grad():
        gt = rasterize(
            means + 0.002 * torch.randn_like(means),
            torch.exp(log_scales),
            None,
            torch.sigmoid(logit_opacities),
            (features + 0.1 * torch.randn_like(features)).clamp(0, 1),
            **camera,
            backend=backend,
        )
    times: dict[str, list[float]] = {"forward": [], "backward": [], "step": [], "total": []}
    cpu_ms: list[float] = []
    visible = 0
    for it in range(warmup + repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = rasterize(
            means,
            torch.exp(log_scales),
            None,
            torch.sigmoid(logit_opacities),
            features,
            **camera,
            backend=backend,
        )
        loss = (out.features - gt.features).abs().mean() + (out.depth - gt.depth).abs().mean()
        t1 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t2 = time.perf_counter()
        optimizer.step()
        t3 = time.perf_counter()
        c3 = time.process_time()
        visible = out.meta["num_visible"]
        if it >= warmup:
            cpu_ms.append(1e3 * (c3 - c0))
            for key, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                times[key].append(1e3 * dt)
    return {
        "median_ms": {k: statistics.median(v) for k, v in times.items()},
        "min_total_ms": min(times["total"]),
        "cpu_ms": statistics.median(cpu_ms),
        "repeats": repeats,
        "num_visible": visible,
        "threads": torch.get_num_threads(),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _run_config(
    width: int, height: int, n: int, backend: str, repeats: int, warmup: int, threads: int
) -> dict:
    spec = json.dumps({"width": width, "height": height, "n": n, "backend": backend, "repeats": repeats,
                       "warmup": warmup, "threads": threads})  # fmt: skip
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", spec], capture_output=True, text=True, check=False, env=_ENV
    )
    if proc.returncode != 0:
        raise RuntimeError(f"worker {spec} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _parse_configs(text: str) -> list[tuple[int, int, int]]:
    out = []
    for item in text.split(","):
        size, n = item.split(":")
        w, h = size.lower().split("x")
        out.append((int(w), int(h), int(n)))
    return out


def _row(label: str, r: dict) -> str:
    m = r["median_ms"]
    return (
        f"{label:<26} {m['total']:>9.1f} {m['forward']:>8.1f} {m['backward']:>8.1f} {m['step']:>7.1f}"
        f" {r['min_total_ms']:>8.1f} {r['cpu_ms']:>8.1f} {r['num_visible']:>8d} {r['peak_rss_mb']:>8.0f}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="320x240:20000,320x240:100000", help="WxH:N,... to time")
    parser.add_argument("--reference-config", default="80x60:2000", help="size for the reference ratio")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", default="1,2", help="torch/OpenMP thread counts, e.g. 2 or 1,2")
    parser.add_argument(
        "--omp-wait-policy",
        choices=("inherit", "passive", "active"),
        default="inherit",
        help="OMP_WAIT_POLICY for the timed processes; passive helps a lot when other jobs share the cores",
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        spec = json.loads(args.worker)
        import torch

        torch.set_num_threads(spec.pop("threads"))
        result = _iteration_worker(spec["width"], spec["height"], spec["n"], spec["backend"],
                                   spec["repeats"], spec["warmup"])  # fmt: skip
        print(json.dumps(result))
        return 0

    if args.omp_wait_policy != "inherit":
        _ENV["OMP_WAIT_POLICY"] = args.omp_wait_policy.upper()
    # Build (or load) the kernel once before timing anything.
    from octosplat.splat.rasterizer import cpu

    cpu.kernel()
    columns = ("total ms", "fwd", "bwd", "step", "min", "CPU ms", "visible", "RSS MB")
    widths = (9, 8, 8, 7, 8, 8, 8, 8)
    header = f"{'config (backend, threads)':<26} " + " ".join(f"{c:>{w}}" for c, w in zip(columns, widths))
    load = os.getloadavg()[0]
    print(
        f"one mapping iteration at 320x240-like sizes: median of {args.repeats} after {args.warmup} warm-up"
    )
    policy = _ENV.get("OMP_WAIT_POLICY", "unset")
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.1f} at start (timings are noisy under load)")
    print(f"OMP_WAIT_POLICY={policy}")
    print(
        "columns: wall-clock medians (total = fwd + bwd + step), min total, CPU time per iteration, peak RSS"
    )
    print(header)
    threads = [int(t) for t in str(args.threads).split(",")]
    for w, h, n in _parse_configs(args.configs):
        target = TARGETS_MS.get((w, h, n))
        for t in threads:
            r = _run_config(w, h, n, "cpu", args.repeats, args.warmup, t)
            verdict = ""
            if target is not None:
                verdict = f"  target <= {target:.0f} ms: " + (
                    "meets" if r["median_ms"]["total"] <= target else "MISSES"
                )
            print(_row(f"{w}x{h} / {n // 1000}k (cpu, {t})", r) + verdict)
    ((w, h, n),) = _parse_configs(args.reference_config)
    t = threads[-1]
    fast = _run_config(w, h, n, "cpu", args.repeats, args.warmup, t)
    ref = _run_config(w, h, n, "reference", max(1, args.repeats // 3), 1, t)
    print(_row(f"{w}x{h} / {n} (cpu, {t})", fast))
    print(_row(f"{w}x{h} / {n} (reference, {t})", ref))
    fm, rm = fast["median_ms"], ref["median_ms"]
    print(
        f"reference / cpu at {w}x{h} with {n} Gaussians: whole iteration {rm['total'] / fm['total']:.0f}x, "
        f"forward {rm['forward'] / fm['forward']:.0f}x, backward {rm['backward'] / fm['backward']:.0f}x"
    )
    status = 0
    return status


if __name__ == "__main__":
    sys.exit(main())
