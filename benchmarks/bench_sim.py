"""Simulator benchmark: one 640x480 frame (RGB + depth + labels), one row scene's generation.

Run: ``python benchmarks/bench_sim.py [--repeats 4] [--rows 1 3 5]``.

Frame: for each greenhouse row given, the camera at the six base waypoints' arm-like poses
(``octosplat.sim.preview.preview_poses``) renders noise-free RGB, z-depth, instances and labels
(``Renderer.render``). Peers, timed right before each render so that both see the same load:

* ``heightfield``: Open3D ``cast_rays`` of a 640x480 camera on a 199,712-triangle height field,
  the reference case of the research notes (27.6 ms on an idle 2-core machine);
* ``cast_rays``: Open3D ``cast_rays`` alone on the scene and the same rays (what the ray cast
  costs; ``render / cast`` is the cost of shading on top).

Reported are medians of per-frame times and of per-pair ratios; ``idle estimate`` scales the
ratio to the height field by 27.6 ms, for machines too busy to time directly (the load average
is printed). Also reported: the numpy reference shading, a full ``observe`` (colour and stereo
depth noise added) and scene generation. Targets: <= 30 ms per frame, <= 2 s per row scene.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import open3d as o3d

from octosplat.sim import render
from octosplat.sim.meshing import grid_triangles
from octosplat.sim.preview import preview_poses
from octosplat.sim.scenes import GreenhouseScene, default_intrinsics

FRAME_TARGET_MS = 30.0
SCENE_TARGET_S = 2.0
HEIGHTFIELD_IDLE_MS = 27.6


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


def bench_frames(scene: GreenhouseScene, peer, repeats: int) -> dict[str, float]:
    """Median milliseconds per 640x480 frame and per-pair ratios, over ``repeats`` x 6 poses."""
    cam = default_intrinsics(640, 480)
    hf_scene, hf_rays = peer
    poses = preview_poses(scene, 7)[1:]  # the six waypoint views
    r = scene.renderer
    for T in poses:  # warm-up: kernel load, ray cache
        r.render(cam, T)
    t_ms: dict[str, list[float]] = {k: [] for k in ("heightfield", "cast", "render", "numpy", "observe")}
    ratio: dict[str, list[float]] = {"cast/hf": [], "render/hf": [], "render/cast": []}
    for _ in range(repeats):
        for T in poses:
            rays, _ = r.cast(cam, T)
            t = time.perf_counter()
            hf_scene.cast_rays(hf_rays)
            hf = time.perf_counter() - t
            t = time.perf_counter()
            r.raycasting_scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
            cast = time.perf_counter() - t
            t = time.perf_counter()
            r.render(cam, T)
            ren = time.perf_counter() - t
            t = time.perf_counter()
            scene.observe(cam, T)
            t_ms["observe"].append(time.perf_counter() - t)
            for k, v in (("heightfield", hf), ("cast", cast), ("render", ren)):
                t_ms[k].append(v)
            ratio["cast/hf"].append(cast / hf)
            ratio["render/hf"].append(ren / hf)
            ratio["render/cast"].append(ren / cast)
        t = time.perf_counter()
        r.render(cam, poses[0], native=False)
        t_ms["numpy"].append(time.perf_counter() - t)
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
    kernel = "compiled" if render._kernel() is not None else "unavailable (numpy path)"
    print(
        f"# sim benchmark: {platform.machine()}, {os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.2f} at start; shading kernel {kernel}"
    )
    peer = heightfield_peer(default_intrinsics(640, 480))
    print("\n## one 640x480 frame (RGB + depth + instances + labels): median ms, median ratios")
    print(
        "| row | triangles | heightfield | cast_rays | render | numpy | observe | cast/hf | render/hf "
        "| render/cast | idle estimate |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    estimates = []
    for row in args.rows:
        scene = GreenhouseScene.create(row=row, replica=1)
        m = bench_frames(scene, peer, args.repeats)
        est = m["render/hf"] * HEIGHTFIELD_IDLE_MS
        estimates.append(est)
        print(
            f"| {row} | {len(scene.mesh.triangles)} | {m['heightfield']:.1f} | {m['cast']:.1f} | "
            f"{m['render']:.1f} | {m['numpy']:.1f} | {m['observe']:.1f} | {m['cast/hf']:.2f} | "
            f"{m['render/hf']:.2f} | {m['render/cast']:.2f} | {est:.1f} ms |"
        )
    med = statistics.median(estimates)
    print(
        f"\nidle estimate over rows: {med:.1f} ms per frame, target {FRAME_TARGET_MS:.0f} ms "
        f"(ratio {med / FRAME_TARGET_MS:.2f})"
    )
    print("\n## one row scene generated (plants, world, lighting bake): median s")
    for row, s in bench_generation(args.rows, args.build_repeats).items():
        print(f"row {row}: {s:.2f} s (target {SCENE_TARGET_S:.0f} s, ratio {s / SCENE_TARGET_S:.2f})")
    print(f"\n# load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
