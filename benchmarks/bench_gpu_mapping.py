"""Benchmark: SGS mapping on a CUDA GPU (gsplat, mapped at 640x480) beside the CPU kernel (320x240).

Both parts map the same posed RGB-D-semantic frames of the analytic toy scene
(:mod:`octosplat.splat.toy_scene`, 640x480, depth noise 0.01 z^2, object-level label noise
P = 0.7) with the ``sgs`` backbone and the paper's mixins (robust mapping, background pruning);
``surfel2d`` (gsplat's ``rasterization_2dgs``) is mapped on the GPU after it, as ``gpu_surfel2d``.
One viewpoint is ``add_frame`` + ``optimize(iterations)``; one iteration is one render + loss +
backward + Adam step (``_mapping_step``, timed with the device synchronised). The GPU part maps at
full resolution (downscale 1) through gsplat; the CPU part maps at 320x240 (downscale 2) through
the compiled CPU kernel. Each part first maps one untimed warm-up viewpoint on a throwaway map.

Prints and writes (``--json``, rewritten after every viewpoint so a run stopped early still
leaves its figures) per part: seconds per viewpoint (each, median, first), per-iteration medians
and 90th percentiles, Gaussians, peak GPU memory; and the GPU median's ratio to the
0.5 s/viewpoint target for an H100-class GPU. Without CUDA or gsplat the GPU part is skipped and
says why; the CPU part still runs.

    python benchmarks/bench_gpu_mapping.py                          # both parts, 60 iterations
    python benchmarks/bench_gpu_mapping.py --quick --json out.json  # tiny sizes (a smoke run)
    python benchmarks/bench_gpu_mapping.py --time-budget 200 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import torch

TARGET_SECONDS_PER_VIEWPOINT = 0.5
"""Mapping-time target per viewpoint (60 iterations, 640x480) on an H100-class GPU, seconds."""

MIXINS = ["robust_mapping", "background_pruning"]


BUNDLED = {
    "sgs": ("sgs", "octosplat_sgs.backbone", "SGSBackbone"),
    "surfel2d": ("surfel2d", "octosplat_surfel2d.backbone", "SurfelBackbone"),
}
"""Backbones with a CUDA path: registry name -> (plugin folder, module, class) for the fallback."""


def _backbone_class(name: str = "sgs") -> type:
    """The backbone class through the plugin registry (as the pipeline builds it), or imported
    from the bundled plugin folder when its entry point is not installed."""
    try:
        from octosplat.plugins import get_registry

        return get_registry().get("backbone", name)
    except Exception as e:  # entry points missing (source tree on PYTHONPATH only)
        folder, module, cls = BUNDLED[name]
        print(
            f"# {name} not found through the registry ({e}); importing it from plugins/{folder}",
            file=sys.stderr,
        )
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins" / folder))
        import importlib

        return getattr(importlib.import_module(module), cls)


def gpu_unavailable_reason() -> str | None:
    """Why the GPU part cannot run here (None when CUDA and gsplat are both present)."""
    if not torch.cuda.is_available():
        return "no CUDA device (torch.cuda.is_available() is False)"
    from octosplat.splat.rasterizer import gsplat_backend

    if not gsplat_backend.gsplat_available():
        return "gsplat is not importable"
    return None


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def _new_backbone(cls: type, device: str, downscale: int, iterations: int, seed: int) -> Any:
    from octosplat.core.interfaces import BuildContext

    config = cls.Config(
        iterations=iterations,
        downscale=downscale,
        mixins=MIXINS,
        raster_backend="gsplat" if device == "cuda" else "cpu",
    )
    return cls(config, BuildContext(seed=seed, device=device))


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def map_viewpoints(
    frames: list,
    device: str,
    downscale: int,
    iterations: int,
    budget_s: float,
    seed: int = 0,
    on_viewpoint: Any = None,
    backbone_name: str = "sgs",
) -> dict[str, Any]:
    """Map ``frames`` one viewpoint at a time with a fresh backbone on ``device``.

    Args:
        frames: posed frames (:class:`octosplat.core.types.Frame`), mapped in order.
        device: ``"cuda"`` (gsplat) or ``"cpu"`` (the compiled CPU kernel).
        downscale: mapping resolution divisor of the frames' resolution.
        iterations: mapping iterations per viewpoint.
        budget_s: no new viewpoint starts after this many seconds (at least one is mapped).
        seed: the backbone's seed.
        on_viewpoint: called with the partial result after each viewpoint (or None).
        backbone_name: the registered backbone (``sgs`` or ``surfel2d``: those with a CUDA path).

    Returns:
        The part's measurements (see the module docstring); seconds are wall seconds.
    """
    cls = _backbone_class(backbone_name)
    k = frames[0].intrinsics
    result: dict[str, Any] = {
        "backbone": backbone_name,
        "device": device,
        "backend": "gsplat" if device == "cuda" else "cpu",
        "frame_width": k.width,
        "frame_height": k.height,
        "width": k.width // downscale,
        "height": k.height // downscale,
        "downscale": downscale,
        "iterations_per_viewpoint": iterations,
        "threads": torch.get_num_threads(),
        "viewpoints": 0,
        "stopped_by_budget": False,
    }
    t_start = time.perf_counter()
    warm = _new_backbone(cls, device, downscale, iterations, seed)
    warm.add_frame(frames[0])
    warm.optimize(min(iterations, 5))
    _sync(device)
    result["warmup_seconds"] = time.perf_counter() - t_start
    del warm
    if device == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()

    backbone = _new_backbone(cls, device, downscale, iterations, seed)
    step_times: list[float] = []
    plain_step = backbone._mapping_step

    def timed_step(index: int) -> Any:
        t0 = time.perf_counter()
        values = plain_step(index)
        _sync(device)
        step_times.append(time.perf_counter() - t0)
        return values

    backbone._mapping_step = timed_step  # optimize() calls it once per iteration
    seconds, adds, gaussians, medians = [], [], [], []
    t_budget = time.perf_counter()
    for frame in frames:
        if seconds and time.perf_counter() - t_budget > budget_s:
            result["stopped_by_budget"] = True
            break
        first = len(step_times)
        _sync(device)
        t0 = time.perf_counter()
        backbone.add_frame(frame)
        _sync(device)
        t1 = time.perf_counter()
        backbone.optimize(iterations)
        _sync(device)
        t2 = time.perf_counter()
        seconds.append(t2 - t0)
        adds.append(t1 - t0)
        gaussians.append(backbone.num_gaussians)
        if len(step_times) > first:
            medians.append(statistics.median(step_times[first:]))
        result.update(
            viewpoints=len(seconds),
            seconds_per_viewpoint=seconds,
            add_frame_seconds=adds,
            gaussians=gaussians,
            iteration_median_per_viewpoint=medians,
            median_seconds_per_viewpoint=statistics.median(seconds),
            first_viewpoint_seconds=seconds[0],
            median_iteration_seconds=statistics.median(step_times) if step_times else None,
            p90_iteration_seconds=_percentile(step_times, 90),
            iterations_timed=len(step_times),
            skipped_steps=backbone.stats.skipped_steps,
        )
        if device == "cuda":
            result["peak_gpu_memory_mb"] = torch.cuda.max_memory_allocated() / 2**20
        if on_viewpoint is not None:
            on_viewpoint(result)
    return result


def machine_info() -> dict[str, Any]:
    """Versions and the device this run measured on."""
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_cuda": torch.version.cuda,
        "cuda_available": torch.cuda.is_available(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "load_average_1min": os.getloadavg()[0],
        "machine": platform.machine(),
    }
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        info.update(
            gpu_name=props.name,
            gpu_capability=f"{props.major}.{props.minor}",
            gpu_memory_gb=props.total_memory / 2**30,
            gpu_multiprocessors=props.multi_processor_count,
        )
    try:
        import gsplat

        info["gsplat"] = getattr(gsplat, "__version__", "unknown")
    except Exception as e:  # not installed or broken
        info["gsplat"] = None
        info["gsplat_error"] = f"{type(e).__name__}: {e}"
    return info


def _write(path: str | None, report: dict[str, Any]) -> None:
    if not path:
        return
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(report, indent=1, default=float))
    tmp.replace(path)


def _summary(name: str, part: dict[str, Any]) -> str:
    if "skipped" in part:
        return f"{name}: skipped ({part['skipped']})"
    if "error" in part:
        return f"{name}: FAILED ({part['error']})"
    it = part.get("median_iteration_seconds")
    it_text = f"{it * 1e3:7.2f} ms" if it is not None else "    n/a"
    return (
        f"{name}: {part['width']}x{part['height']} {part['backend']:<6} {part['viewpoints']:>2} vp  "
        f"median {part['median_seconds_per_viewpoint']:6.3f} s/vp "
        f"(first {part['first_viewpoint_seconds']:.3f})"
        f"  iteration median {it_text}  gaussians {part['gaussians'][-1]}"
    )


def _run_part(report: dict, key: str, args: argparse.Namespace, frames: list, device: str, **kw) -> None:
    def save(partial: dict[str, Any]) -> None:
        report[key] = partial
        _write(args.json, report)

    try:
        report[key] = map_viewpoints(
            frames, device, iterations=args.iterations, seed=args.seed, on_viewpoint=save, **kw
        )
    except Exception as e:  # a broken backend must not lose the other part's figures
        traceback.print_exc()
        report[key] = {**report.get(key, {}), "error": f"{type(e).__name__}: {e}"}
    _write(args.json, report)
    print(_summary(key, report[key]), flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--quick", action="store_true", help="tiny sizes: 64x48 frames, 2 viewpoints, 3 iterations"
    )
    p.add_argument("--width", type=int, default=640, help="frame width, px")
    p.add_argument("--height", type=int, default=480, help="frame height, px")
    p.add_argument("--iterations", type=int, default=60, help="mapping iterations per viewpoint")
    p.add_argument("--gpu-viewpoints", type=int, default=8)
    p.add_argument("--cpu-viewpoints", type=int, default=4)
    p.add_argument("--cpu-downscale", type=int, default=2, help="CPU mapping resolution divisor")
    p.add_argument("--skip-gpu", metavar="REASON", help="skip the GPU part, giving this reason")
    p.add_argument("--skip-cpu", action="store_true", help="skip the CPU part")
    p.add_argument(
        "--gpu-backbones",
        default="sgs,surfel2d",
        help="backbones mapped on the GPU, in order (sgs: the part the target is for; surfel2d: "
        "gsplat's rasterization_2dgs, reported as gpu_surfel2d)",
    )
    p.add_argument("--time-budget", type=float, default=0.0, help="seconds for both parts (0: none)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write every figure to this file")
    args = p.parse_args(argv)
    if args.quick:
        args.width, args.height, args.iterations = 64, 48, 3
        args.gpu_viewpoints, args.cpu_viewpoints = min(args.gpu_viewpoints, 2), min(args.cpu_viewpoints, 2)
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    from octosplat.splat.toy_scene import toy_frames

    report: dict[str, Any] = {
        "benchmark": "gpu_mapping",
        "quick": args.quick,
        "target_seconds_per_viewpoint": TARGET_SECONDS_PER_VIEWPOINT,
        "iterations_per_viewpoint": args.iterations,
        "scene": "toy_scene (depth noise 0.01 z^2, label noise P = 0.7)",
        "mixins": MIXINS,
        "machine": machine_info(),
    }
    n = max(args.gpu_viewpoints, args.cpu_viewpoints, 1)
    frames = toy_frames(n, args.width, args.height, seed=args.seed, depth_noise=0.01, p_correct=0.7)
    report["frame_seconds"] = time.perf_counter() - t0
    budget = args.time_budget if args.time_budget > 0 else float("inf")
    spent = time.perf_counter() - t0
    reason = args.skip_gpu or gpu_unavailable_reason()
    if reason:
        report["gpu"] = {"skipped": reason}
        print(_summary("gpu", report["gpu"]), flush=True)
    else:  # the GPU parts first: SGS's figure is the one this benchmark exists for
        names = [b for b in args.gpu_backbones.split(",") if b] or ["sgs"]
        gpu_end = spent + (budget - spent) * (0.6 if not args.skip_cpu else 0.95)
        for i, name in enumerate(names):
            share = (gpu_end - (time.perf_counter() - t0)) / (len(names) - i)
            key = "gpu" if name == "sgs" else f"gpu_{name}"
            _run_part(
                report, key, args, frames[: args.gpu_viewpoints], "cuda",
                downscale=1, budget_s=share, backbone_name=name,
            )  # fmt: skip
        report.setdefault("gpu", {"skipped": "sgs not in --gpu-backbones"})
    spent = time.perf_counter() - t0
    if args.skip_cpu:
        report["cpu"] = {"skipped": "--skip-cpu"}
    else:
        share = (budget - spent) * 0.9
        _run_part(
            report,
            "cpu",
            args,
            frames[: args.cpu_viewpoints],
            "cpu",
            downscale=args.cpu_downscale,
            budget_s=share,
        )
    gpu, cpu = report["gpu"], report["cpu"]
    if "median_seconds_per_viewpoint" in gpu:
        report["gpu_ratio_vs_target"] = gpu["median_seconds_per_viewpoint"] / TARGET_SECONDS_PER_VIEWPOINT
        print(
            f"gpu median / target {TARGET_SECONDS_PER_VIEWPOINT} s/vp: {report['gpu_ratio_vs_target']:.2f}"
            + (" (--quick sizes: not comparable)" if args.quick else ""),
            flush=True,
        )
    if gpu.get("median_iteration_seconds") and cpu.get("median_iteration_seconds"):
        report["cpu_over_gpu_iteration_time"] = (
            cpu["median_iteration_seconds"] / gpu["median_iteration_seconds"]
        )
    report["wall_seconds"] = time.perf_counter() - t0
    _write(args.json, report)
    m = report["machine"]
    print(
        f"# {m.get('gpu_name', 'no GPU')}, torch {m['torch']} (CUDA {m['torch_cuda']}), "
        f"gsplat {m['gsplat']}, "
        f"{m['torch_threads']} threads of {m['cpu_count']} CPUs, load {m['load_average_1min']:.1f}",
        flush=True,
    )
    failed = any(
        "error" in part
        for key, part in report.items()
        if key.startswith(("gpu", "cpu")) and isinstance(part, dict)
    )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
