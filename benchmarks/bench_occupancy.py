"""Occupancy benchmark: frame integration against pyoctomap, and gain scoring of 20 candidates.

Run: ``python benchmarks/bench_occupancy.py [--repeats 5] [--frames 6] [--threads 0]``.

Integration: the same simulated 640x480 RGB-D frames (Open3D ray casting of a plant row) go into
``semantic_voxels`` (``integrate``) and into pyoctomap's ``OcTree.insertPointCloud`` (the points
``Frame.backproject`` gives, max range 1.0 m, with and without ``discretize``), at 0.05 m and
0.01 m. Each repeat builds both maps from empty and integrates every frame; the per-frame times of
all repeats are pooled and their median reported. OctoMap's time excludes back-projection; ours
includes it. Scoring: 20 candidate viewpoints on a 0.4 m sphere around a fruit, scored with UVC and
OSAMCEP on the 0.05 m map built from the frames.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "occupancy"))

from occupancy_scenes import plant_row, row_poses  # noqa: E402

from octosplat.core.geometry import look_at  # noqa: E402
from octosplat.core.types import CameraIntrinsics, Target, Viewpoint  # noqa: E402
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap  # noqa: E402


def _median_ms(values: list[float]) -> float:
    return 1e3 * statistics.median(values)


def bench_integration(frames, resolution: float, repeats: int, threads: int) -> dict[str, float]:
    """Median seconds per frame for ours and for OctoMap (discretize on and off)."""
    import pyoctomap

    ours, om_disc, om_full = [], [], []
    clouds = [(f.backproject(), f.camera_center) for f in frames]
    for _ in range(repeats):
        m = SemanticVoxelMap(SemanticVoxelConfig(resolution=resolution, num_threads=threads))
        for f in frames:
            t = time.perf_counter()
            m.integrate(f)
            ours.append(time.perf_counter() - t)
        for store, disc in ((om_disc, True), (om_full, False)):
            if not disc and resolution < 0.02 and store:
                continue  # one pass of the slow mode is enough at fine resolution
            tree = pyoctomap.OcTree(resolution)
            for pts, origin in clouds:
                t = time.perf_counter()
                tree.insertPointCloud(pts, origin, max_range=1.0, discretize=disc)
                store.append(time.perf_counter() - t)
    return {
        "ours": _median_ms(ours),
        "octomap_discretize": _median_ms(om_disc),
        "octomap_rays": _median_ms(om_full),
    }


def candidates(centre: np.ndarray, n: int = 20, radius: float = 0.4) -> list[Viewpoint]:
    """``n`` viewpoints on the near half-sphere (towards -y) around ``centre``, looking at it."""
    out = []
    golden = np.pi * (3.0 - np.sqrt(5.0))
    for i in range(n):
        z = 0.8 * (1.0 - 2.0 * (i + 0.5) / n)
        r = np.sqrt(1.0 - z * z)
        az = golden * i
        d = np.array([r * np.cos(az), -abs(r * np.sin(az)) - 0.2, z])
        eye = centre + radius * d / np.linalg.norm(d)
        out.append(Viewpoint(look_at(eye, centre), kind="exploitation", target_id=0))
    return out


def fruit_target(m: SemanticVoxelMap, radius: float = 0.06) -> Target:
    """A fruit target: the fruit voxels within ``radius`` of the first fruit voxel (one fruit)."""
    fruit = m.occupied_points(label=1)
    if len(fruit) == 0:
        return Target(centroid=np.array([0.5, 0.5, 0.5]), extent=np.full(3, 0.08))
    near = fruit[np.linalg.norm(fruit - fruit[0], axis=1) < radius]
    return Target(
        centroid=near.mean(axis=0), extent=near.max(axis=0) - near.min(axis=0), num_points=len(near)
    )


def bench_scoring(frames, repeats: int) -> dict[str, float]:
    """Median milliseconds to score 20 candidates with UVC, OSAMCEP and both, at 0.05 m."""
    from octosplat.gains.osamcep import OSAMCEP
    from octosplat.gains.uvc import UVC

    m = SemanticVoxelMap(SemanticVoxelConfig(resolution=0.05))
    for f in frames:
        m.integrate(f)
    targets = [fruit_target(m)]
    centre = targets[0].centroid
    vps = candidates(centre)
    uvc, osa = UVC(UVC.Config()), OSAMCEP(OSAMCEP.Config())
    times: dict[str, list[float]] = {"uvc": [], "osamcep": [], "both": []}
    for _ in range(repeats):
        t = time.perf_counter()
        uvc.score(m, vps, targets)
        t1 = time.perf_counter()
        osa.score(m, vps, targets)
        t2 = time.perf_counter()
        times["uvc"].append(t1 - t)
        times["osamcep"].append(t2 - t1)
        times["both"].append(t2 - t)
    return {k: _median_ms(v) for k, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--threads", type=int, default=0, help="OpenMP threads of our kernels (0: all cores)")
    args = ap.parse_args(argv)
    K = CameraIntrinsics.from_fov(640, 480, 60.0)
    scene = plant_row(0)
    frames = [scene.render(K, T, i) for i, T in enumerate(row_poses(args.frames, seed=1))]
    SemanticVoxelMap(SemanticVoxelConfig()).integrate(frames[0])  # build / load the kernels first
    print(
        f"machine: {platform.machine()}, {platform.processor() or 'cpu'}; "
        f"{args.frames} frames x {args.repeats} repeats"
    )
    print("integrate one 640x480 frame (median ms per frame)")
    print(f"{'res':>6} {'ours':>9} {'octomap':>9} {'octomap':>10} {'speed-up':>9}")
    print(f"{'(m)':>6} {'':>9} {'discret.':>9} {'all rays':>10} {'(best)':>9}")
    for res in (0.05, 0.01):
        r = bench_integration(frames, res, args.repeats, args.threads)
        best = min(r["octomap_discretize"], r["octomap_rays"])
        print(
            f"{res:6.2f} {r['ours']:9.2f} {r['octomap_discretize']:9.2f} {r['octomap_rays']:10.2f} "
            f"{best / r['ours']:8.1f}x"
        )
    s = bench_scoring(frames, args.repeats)
    print("score 20 candidates at 0.05 m (median ms)")
    print(f"  UVC {s['uvc']:.1f}   OSAMCEP {s['osamcep']:.1f}   both {s['both']:.1f}   (goal <= 100)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
