"""Occupancy benchmark: frame integration against pyoctomap, and gain scoring of 20 candidates.

Run: ``python benchmarks/bench_occupancy.py [--repeats 3] [--frames 6] [--threads 0] [--scene greenhouse]``.

Integration: the same 640x480 RGB-D frames of the simulated greenhouse row (``octosplat.sim``,
stereo-like depth noise, ground-truth labels; ``--scene boxes`` uses the Open3D test scene
instead) go into ``semantic_voxels`` (``integrate``) and into pyoctomap's
``OcTree.insertPointCloud`` (the points ``Frame.backproject`` gives, max range 1.0 m, with and
without ``discretize``), at 0.05 m and 0.01 m. Each repeat builds every map from empty and
integrates all frames; per-frame wall-clock and CPU times of all repeats are pooled and their
medians reported. OctoMap's time excludes back-projection; ours includes it. The speed-up compares
against OctoMap's faster mode, in the same run; the target is a speed-up of at least 5x in wall-clock
and in CPU time, and each is also printed as a ratio to it (>= 1 meets it). On a shared machine the
CPU-time ratio is the steadier number.

Scoring: 20 candidates on a 0.4 m sphere around one fruit (from the 0.05 m map of the frames),
scored with UVC and OSAMCEP.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "occupancy"))

from octosplat.core.geometry import look_at  # noqa: E402
from octosplat.core.types import CameraIntrinsics, SemanticClass, Target, Viewpoint  # noqa: E402
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap  # noqa: E402

SPEEDUP_TARGET = 5.0
"""Wanted speed-up over OctoMap's faster mode, in wall-clock and in CPU time."""


class Timer:
    """Wall-clock and process CPU time of a block, appended to two lists."""

    def __init__(self, wall: list[float], cpu: list[float]) -> None:
        self.wall, self.cpu = wall, cpu

    def __enter__(self) -> Timer:
        self.t, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall.append(time.perf_counter() - self.t)
        self.cpu.append(time.process_time() - self.c)


def ms(values: list[float]) -> float:
    """Median in milliseconds."""
    return 1e3 * statistics.median(values)


def greenhouse_frames(n: int, K: CameraIntrinsics) -> list:
    """``n`` frames along the simulated greenhouse row 1, 0.45-0.6 m from the plants."""
    from octosplat.sim.scenes import GreenhouseScene

    scene = GreenhouseScene.create(row=1, seed=0)
    rng = np.random.default_rng(1)
    frames = []
    for x in np.linspace(0.1, 1.4, n):
        eye = np.array([x, -rng.uniform(0.45, 0.6), rng.uniform(0.3, 0.9)])
        target = np.array([x + rng.uniform(-0.15, 0.15), 0.0, rng.uniform(0.3, 0.9)])
        f = scene.observe(K, look_at(eye, target))
        frames.append(f.with_segmentation(f.ground_truth.labels, np.ones(f.depth.shape, np.float32)))
    return frames


def box_frames(n: int, K: CameraIntrinsics) -> list:
    """``n`` frames of the Open3D plant-row test scene."""
    from occupancy_scenes import plant_row, row_poses

    scene = plant_row(0)
    return [scene.render(K, T, i) for i, T in enumerate(row_poses(n, seed=1))]


def bench_integration(frames, resolution: float, repeats: int, threads: int) -> dict[str, float]:
    """Median per-frame milliseconds (wall and CPU) of ours and of OctoMap's two modes."""
    import pyoctomap

    t: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in ("ours", "disc", "rays")}
    clouds = [(f.backproject(), f.camera_center) for f in frames]
    for rep in range(repeats):
        m = SemanticVoxelMap(SemanticVoxelConfig(resolution=resolution, num_threads=threads))
        for f in frames:
            with Timer(*t["ours"]):
                m.integrate(f)
        for key, disc in (("disc", True), ("rays", False)):
            if key == "rays" and rep > 0 and resolution < 0.02:
                continue  # the slow mode once is enough at fine resolution
            tree = pyoctomap.OcTree(resolution)
            for pts, origin in clouds:
                with Timer(*t[key]):
                    tree.insertPointCloud(pts, origin, max_range=1.0, discretize=disc)
    out = {f"{k}_{w}": ms(v[i]) for k, v in t.items() for i, w in enumerate(("wall", "cpu"))}
    # per frame, the fastest of the repeats (times are stored frame after frame, repeat after repeat)
    n = len(frames)
    per_frame = {k: np.array(v[0]).reshape(-1, n).min(axis=0) for k, v in t.items()}
    out.update({f"{k}_best": 1e3 * float(np.median(v)) for k, v in per_frame.items()})
    fastest_om = np.minimum(per_frame["disc"], per_frame["rays"])
    out["best_ratio"] = float(np.median(fastest_om / per_frame["ours"]))
    out["memory_mb"] = m.memory_bytes() / 1e6
    out["voxels"] = float(sum(m.counts()[k] for k in ("free", "occupied")))
    return out


def fruit_target(m: SemanticVoxelMap, radius: float = 0.06) -> Target:
    """A fruit target: the fruit voxels within ``radius`` of one fruit voxel (one fruit)."""
    fruit = m.occupied_points(label=int(SemanticClass.FRUIT))
    if len(fruit) == 0:
        return Target(centroid=np.array([0.5, 0.0, 0.5]), extent=np.full(3, 0.08))
    near = fruit[np.linalg.norm(fruit - fruit[len(fruit) // 2], axis=1) < radius]
    return Target(
        centroid=near.mean(axis=0), extent=near.max(axis=0) - near.min(axis=0), num_points=len(near)
    )


def candidates(centre: np.ndarray, n: int = 20, radius: float = 0.4) -> list[Viewpoint]:
    """``n`` viewpoints on the aisle-side half-sphere (towards -y) around ``centre``, looking at it."""
    out = []
    golden = np.pi * (3.0 - np.sqrt(5.0))
    for i in range(n):
        z = 0.8 * (1.0 - 2.0 * (i + 0.5) / n)
        r = np.sqrt(1.0 - z * z)
        d = np.array([r * np.cos(golden * i), -abs(r * np.sin(golden * i)) - 0.2, z])
        eye = centre + radius * d / np.linalg.norm(d)
        out.append(Viewpoint(look_at(eye, centre), kind="exploitation", target_id=0))
    return out


def bench_scoring(frames, repeats: int, threads: int, resolution: float = 0.05) -> dict[str, float]:
    """Median milliseconds (wall and CPU) to score 20 candidates with UVC, OSAMCEP and both."""
    from octosplat.gains import OSAMCEP, UVC

    m = SemanticVoxelMap(SemanticVoxelConfig(resolution=resolution, num_threads=threads))
    for f in frames:
        m.integrate(f)
    targets = [fruit_target(m)]
    vps = candidates(targets[0].centroid)
    uvc, osa = UVC(UVC.Config()), OSAMCEP(OSAMCEP.Config())
    uvc.score(m, vps, targets)  # warm up
    t: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in ("uvc", "osamcep", "both")}
    for _ in range(repeats):
        with Timer(*t["both"]):
            with Timer(*t["uvc"]):
                uvc.score(m, vps, targets)
            with Timer(*t["osamcep"]):
                osa.score(m, vps, targets)
    return {f"{k}_{w}": ms(v[i]) for k, v in t.items() for i, w in enumerate(("wall", "cpu"))}


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--threads", type=int, default=0, help="OpenMP threads of our kernels (0: all cores)")
    ap.add_argument("--scene", choices=("greenhouse", "boxes"), default="greenhouse")
    args = ap.parse_args(argv)
    if args.scene == "greenhouse":
        from octosplat.sim.scenes import default_intrinsics

        K = default_intrinsics(640, 480)
        frames = greenhouse_frames(args.frames, K)
    else:
        K = CameraIntrinsics.from_fov(640, 480, 60.0)
        frames = box_frames(args.frames, K)
    SemanticVoxelMap(SemanticVoxelConfig()).integrate(frames[0])  # build / load the kernels first
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load average {load:.1f}")
    print(
        f"scene {args.scene}, {args.frames} frames x {args.repeats} repeats, threads {args.threads or 'all'}"
    )
    print(
        "integrate one 640x480 frame: median ms per frame, wall (cpu) [each frame's fastest repeat, median]"
    )
    print(f"{'res':>5} {'ours':>23} {'octomap discr.':>24} {'octomap rays':>24} {'speed-up':>24}  memory")
    targets = []
    for res in (0.05, 0.01):
        r = bench_integration(frames, res, args.repeats, args.threads)
        best = "disc" if r["disc_wall"] <= r["rays_wall"] else "rays"
        ours = f"{r['ours_wall']:7.1f} ({r['ours_cpu']:5.1f}) [{r['ours_best']:5.1f}]"
        disc = f"{r['disc_wall']:8.1f} ({r['disc_cpu']:5.1f}) [{r['disc_best']:5.1f}]"
        rays = f"{r['rays_wall']:8.1f} ({r['rays_cpu']:5.1f}) [{r['rays_best']:5.1f}]"
        fast = r["best_ratio"]
        wall, cpu = r[best + "_wall"] / r["ours_wall"], r[best + "_cpu"] / r["ours_cpu"]
        gain = f"{wall:6.1f}x ({cpu:5.1f}x) [{fast:4.1f}x]"
        print(f"{res:5.2f} {ours} {disc} {rays} {gain}  {r['memory_mb']:.1f} MB, {r['voxels']:.0f} voxels")
        targets.append(f"{res:.2f} m: wall {wall / SPEEDUP_TARGET:.2f}, cpu {cpu / SPEEDUP_TARGET:.2f}")
    print(f"speed-up / target ({SPEEDUP_TARGET:.0f}x): " + "; ".join(targets))
    print("score 20 candidates: median ms, wall (cpu); goal <= 100 for both at 0.05 m")
    for res in (0.05, 0.01):
        s = bench_scoring(frames, max(args.repeats, 5), args.threads, res)
        parts = [f"{k} {s[k + '_wall']:.1f} ({s[k + '_cpu']:.1f})" for k in ("uvc", "osamcep", "both")]
        print(f"  {res:.2f} m: " + "   ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
