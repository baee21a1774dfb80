"""Benchmark: one forward + backward of the CPU surfel (2DGS) kernel beside the core 3D kernel.

Same workload as ``bench_rasterizer.py``: N primitives on a plant-row-like surface 0.4-1.0 m from
the camera (about 1 px), opacity 0.5, D = 6 features. Surfels get random orientations and both
tangent scales equal to the 3D Gaussians' radius. The loss sums every image each rasterizer
renders (surfels: features, depth, alpha, normals, distortion; 3D: features, depth, alpha).
Prints medians of ``--repeats`` interleaved runs after one warm-up and the surfel / 3D time ratio against
the core kernel both isotropic (quats None, the mapping workload) and anisotropic.

    python benchmarks/bench_surfel2d.py                       # 320x240, 20k and 100k
    python benchmarks/bench_surfel2d.py --sizes 50000 --repeats 9
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from octosplat.splat.rasterizer import rasterize
from octosplat_surfel2d.rasterizer import rasterize_surfels
from octosplat_surfel2d.rasterizer.testing import plant_row_surfels


def _time_interleaved(fns: dict, repeats: int) -> dict[str, tuple[float, float, float]]:
    """Median (total, forward, backward) ms of each ``fn() -> loss``, after one warm-up each.

    The rasterizers take turns within every repeat, so a change of machine load (the cores may be
    shared) falls on all of them alike and the ratios stay meaningful.
    """
    for fn in fns.values():
        fn().backward()
    fwd: dict[str, list[float]] = {k: [] for k in fns}
    bwd: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            loss = fn()
            t1 = time.perf_counter()
            loss.backward()
            t2 = time.perf_counter()
            fwd[name].append((t1 - t0) * 1e3)
            bwd[name].append((t2 - t1) * 1e3)
    return {
        k: (
            statistics.median(f + b for f, b in zip(fwd[k], bwd[k])),
            statistics.median(fwd[k]),
            statistics.median(bwd[k]),
        )
        for k in fns
    }


def bench(n: int, width: int, height: int, repeats: int) -> dict[str, tuple[float, float, float]]:
    """Times of the three rasterizers on the same N, opacities and features."""
    scene = plant_row_surfels(n, width, height, d=6)
    camera = {k: scene[k] for k in ("viewmat", "K", "width", "height")}
    means = scene["means"].clone().requires_grad_(True)
    quats = scene["quats"].clone().requires_grad_(True)
    scales2 = scene["scales"].clone().requires_grad_(True)
    scales3 = torch.cat([scene["scales"], scene["scales"][:, :1]], dim=1).clone().requires_grad_(True)
    opac = scene["opacities"].clone().requires_grad_(True)
    feats = scene["features"].clone().requires_grad_(True)

    def surfels():
        out = rasterize_surfels(means, quats, scales2, opac, feats, **camera, backend="cpu")
        return (
            out.features.sum() + out.depth.sum() + out.alpha.sum() + out.normals.sum() + out.distortion.sum()
        )

    def gaussians(q):
        def run():
            out = rasterize(means, scales3, q, opac, feats, **camera, backend="cpu")
            return out.features.sum() + out.depth.sum() + out.alpha.sum()

        return run

    fns = {"surfel 2DGS": surfels, "3D isotropic": gaussians(None), "3D anisotropic": gaussians(quats)}
    return _time_interleaved(fns, repeats)


def main() -> None:
    """Parse arguments, run, print a table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20_000, 100_000], help="primitive counts")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch / OpenMP threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"{args.width}x{args.height}, torch threads {torch.get_num_threads()}, medians of {args.repeats} (ms)"
    )
    print(f"{'N':>8} {'rasterizer':<16} {'fwd+bwd':>9} {'fwd':>8} {'bwd':>8}")
    for n in args.sizes:
        res = bench(n, args.width, args.height, args.repeats)
        for name, (tot, fwd, bwd) in res.items():
            print(f"{n:>8} {name:<16} {tot:9.1f} {fwd:8.1f} {bwd:8.1f}")
        s = res["surfel 2DGS"][0]
        iso, aniso = res["3D isotropic"][0], res["3D anisotropic"][0]
        print(
            f"{n:>8} ratio surfel / 3D: {s / iso:.2f}x isotropic, {s / aniso:.2f}x anisotropic (target <= 2x)"
        )


if __name__ == "__main__":
    main()
