"""Simulator benchmark: one 640x480 frame (RGB + depth + labels), one row scene's generation.

Run: ``python benchmarks/bench_sim.py [--repeats 4] [--rows 1 3 5]``.

Frame: for each greenhouse row given, the camera at the six base waypoints' arm-like poses
(``octosplat.sim.preview.preview_poses``) renders noise-free RGB, z-depth, instances and labels
(``Renderer.render``) with both visibility passes side by side, in alternating order pose after
pose so that both see the same load: ``raster`` (the compiled z-buffer rasteriser, the default)
and ``raycast`` (Open3D's ``cast_rays``, the reference). For each: the median wall time of a
frame and of its visibility pass with the rays' generation (``cast``), and the median process
CPU time of a frame (every thread's: it stays meaningful on a machine shared with other jobs,
where wall time is noisy).
``raycast/raster`` is the median of per-pose ratios of frame times.

Peer, timed right before each pose: ``heightfield``, Open3D ``cast_rays`` of a 640x480 camera on
a 199,712-triangle height field, the reference case of the research notes (27.6 ms on an idle
2-core machine); ``idle estimate`` scales the raster frame's ratio to it by 27.6 ms, for machines
too busy to time directly (the load average is printed). Also reported: the numpy reference
shading, a full ``observe`` (colour and stereo depth noise added) and scene generation. Targets:
<= 30 ms per frame, <= 2 s per row scene.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import open3d as o3d

from octosplat.sim import raster, render
from octosplat.sim.meshing import grid_triangles
from octosplat.sim.preview import preview_poses
from octosplat.sim.scenes import GreenhouseScene, default_intrinsics

FRAME_TARGET_MS = 30.0
SCENE_TARGET_S = 2.0
HEIGHTFIELD_IDLE_MS = 27.6
BACKENDS = ("raster", "raycast")


def heightfield_peer(cam) -> tuple[o3d.t.geometry.RaycastingScene, o3d.core.Tensor]:
    """A 317 x 317 vertex height field (199,712 triangles) and a camera looking down on it."""
    n = 317
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    z = 0.05 * np.sin(6 * x) * np.cos(5 * y)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(grid_triangles(n, n).astype(np.uint32)))
    d = render.camera_rays(cam) * np.float32([1, -1, -1])
    rays = np.concatenate([np.tile(np.float32([0, 0, 1.2]), (len(d), 1)), d], 1)
    return scene, o3d.core.Tensor(np.ascontiguousarray(rays))


def _timed(fn, *args, **kwargs) -> tuple[float, float]:
    """Wall and process CPU seconds of one call."""
    t, c = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    return time.perf_counter() - t, time.process_time() - c


def bench_frames(scene: GreenhouseScene, peer, repeats: int) -> dict[str, float]:
    """Medians over ``repeats`` x 6 poses: ms per 640x480 frame and per visibility pass of each
    backend (wall and process CPU), per-pose ratios, the height-field peer, numpy and observe."""
    cam = default_intrinsics(640, 480)
    hf_scene, hf_rays = peer
    poses = preview_poses(scene, 7)[1:]  # the six waypoint views
    r = scene.renderer
    for T in poses:  # warm-up: kernel loads, ray cache, Open3D's BVH
        for b in BACKENDS:
            r.render(cam, T, backend=b)
    t_ms: dict[str, list[float]] = {"heightfield": [], "numpy": [], "observe": []}
    for b in BACKENDS:
        t_ms.update({f"{b}": [], f"{b} cpu": [], f"{b} cast": []})
    ratio: dict[str, list[float]] = {"raycast/raster": [], "raster/hf": []}
    n = 0
    for _ in range(repeats):
        for T in poses:
            t_ms["heightfield"].append(_timed(hf_scene.cast_rays, hf_rays)[0])
            frame = {}
            for b in BACKENDS[:: 1 if n % 2 == 0 else -1]:  # alternate which goes first
                wall, cpu = _timed(r.render, cam, T, backend=b)
                t_ms[b].append(wall)
                t_ms[f"{b} cpu"].append(cpu)
                t_ms[f"{b} cast"].append(_timed(r.cast, cam, T, backend=b)[0])
                frame[b] = wall
            n += 1
            ratio["raycast/raster"].append(frame["raycast"] / frame["raster"])
            ratio["raster/hf"].append(frame["raster"] / t_ms["heightfield"][-1])
            t_ms["observe"].append(_timed(scene.observe, cam, T)[0])
        t_ms["numpy"].append(_timed(r.render, cam, poses[0], native=False)[0])
    out = {k: 1e3 * statistics.median(v) for k, v in t_ms.items()}
    out.update({k: statistics.median(v) for k, v in ratio.items()})
    return out


def bench_generation(rows: list[int], repeats: int) -> dict[int, float]:
    """Median seconds to build each row's scene (plants, world, lighting bake)."""
    out = {}
    for row in rows:
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            GreenhouseScene.create(row=row, replica=1)
            ts.append(time.perf_counter() - t)
        out[row] = statistics.median(ts)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=4, help="repeats of the six poses per row")
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 3, 5], help="greenhouse rows to time")
    ap.add_argument("--build-repeats", type=int, default=3, help="scene builds per row")
    args = ap.parse_args()
    import torch  # after octosplat, which sets OpenMP's wait policy before torch loads libgomp

    shade = "compiled" if render._kernel() is not None else "unavailable (numpy path)"
    ras = "compiled" if raster.kernel() is not None else "unavailable (ray cast instead)"
    print(
        f"# sim benchmark: {platform.machine()}, {os.cpu_count()} cores, {torch.get_num_threads()} "
        f"threads, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, load average "
        f"{os.getloadavg()[0]:.2f} at start; shading kernel {shade}, rasterisation kernel {ras}"
    )
    peer = heightfield_peer(default_intrinsics(640, 480))
    print("\n## one 640x480 frame (RGB + depth + instances + labels): median ms, median ratios")
    print(
        "| row | triangles | raster | raster CPU | raster cast | raycast | raycast CPU | raycast cast "
        "| raycast/raster | heightfield | numpy | observe | idle estimate |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    estimates = []
    for row in args.rows:
        scene = GreenhouseScene.create(row=row, replica=1)
        m = bench_frames(scene, peer, args.repeats)
        est = m["raster/hf"] * HEIGHTFIELD_IDLE_MS
        estimates.append(est)
        print(
            f"| {row} | {len(scene.mesh.triangles)} | {m['raster']:.1f} | {m['raster cpu']:.1f} | "
            f"{m['raster cast']:.1f} | {m['raycast']:.1f} | {m['raycast cpu']:.1f} | "
            f"{m['raycast cast']:.1f} | {m['raycast/raster']:.2f} | {m['heightfield']:.1f} | "
            f"{m['numpy']:.1f} | {m['observe']:.1f} | {est:.1f} ms |"
        )
    med = statistics.median(estimates)
    print(
        f"\nidle estimate over rows (raster): {med:.1f} ms per frame, target {FRAME_TARGET_MS:.0f} ms "
        f"(ratio {med / FRAME_TARGET_MS:.2f})"
    )
    print("\n## one row scene generated (plants, world, lighting bake): median s")
    for row, s in bench_generation(args.rows, args.build_repeats).items():
        print(f"row {row}: {s:.2f} s (target {SCENE_TARGET_S:.0f} s, ratio {s / SCENE_TARGET_S:.2f})")
    print(f"\n# load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
