"""Planning benchmark: the Lite 6 FK table (build, cache load, projection) and full planning steps.

Run: ``python benchmarks/bench_planning.py [--repeats 5] [--scans 3] [--threads 2]``.

FK table: built from scratch into an empty cache folder (``--repeats`` times), then loaded from
that cache; the default ``robot.grid`` is used. Planning step: the simulated greenhouse row 1 seen
from its first base waypoint; ``--scans`` frames chosen by the planner itself (starting from an
empty map, so the first ones are bootstrap views) are rendered, segmented with the simulator's
ground truth and integrated into the 0.05 m ``semantic_voxels`` map; fruit targets come from
the ground-truth fruit surface points standing in for converged fruit Gaussians. Then
``plan_step`` (sampling, reachability, collision filter, UVC / OSAMCEP gains, then the planner)
runs ``--repeats`` times on that map: the graph planner with the ``sum`` and the ``union``
utility, then the greedy next-best-view planner. Medians are printed
with their ratio to the targets of the planning brief (<= 10 s build, <= 0.5 s load,
<= 0.5 s per planning step); a ratio below 1 meets the target.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time

import numpy as np
import torch

from octosplat.core.types import Viewpoint
from octosplat.planning.sampling import SamplerConfig
from octosplat.planning.selection import STAGES, plan_step
from octosplat.planning.targets import targets_from_gaussians
from octosplat.plugins import get_registry
from octosplat.robot.config import RobotConfig
from octosplat.robot.model import ArmModel
from octosplat.robot.reachability import ReachabilityTable, cache_path

BUILD_TARGET_S, LOAD_TARGET_S, STEP_TARGET_S = 10.0, 0.5, 0.5


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


def _against(label: str, seconds: float, target: float) -> str:
    return f"{label}median {seconds:7.3f} s   target {target:.1f} s   ratio {seconds / target:.3f}"


def bench_table(repeats: int) -> tuple[ArmModel, ReachabilityTable]:
    model = ArmModel(RobotConfig())
    builds, loads = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for f in list(cache_path(model, tmp).parent.glob("*.npz")):
                f.unlink()
            t = time.perf_counter()
            table = ReachabilityTable.load_or_build(model, tmp)
            builds.append(time.perf_counter() - t)
        for _ in range(repeats):
            t = time.perf_counter()
            table = ReachabilityTable.load_or_build(model, tmp)
            loads.append(time.perf_counter() - t)
    b, lo = _median(builds), _median(loads)
    print(f"FK table: grid {model.config.grid}, {table.evaluated:,} configurations, {len(table):,} reachable")
    print(_against("  build + cache   ", b, BUILD_TARGET_S))
    print(_against("  load from cache ", lo, LOAD_TARGET_S))
    rng = np.random.default_rng(0)
    q = rng.uniform(model.lower, model.upper, (4000, 6))
    q[:, [0, 3, 5]] = rng.uniform(-np.pi, np.pi, (4000, 3))
    q = q[model.self_collision_free(model.frame_poses(q))][:1000]
    T = model.camera_pose(q)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        pr = table.project(T, np.zeros(6))
        times.append(time.perf_counter() - t)
    print(
        f"  projection of {len(T)} random reachable poses: median {_median(times) * 1e3:.1f} ms; "
        f"error median {np.median(pr.position_error) * 100:.1f} cm / "
        f"{np.degrees(np.median(pr.angle_error)):.1f} deg, "
        f"{pr.ok.mean() * 100:.0f} % within tolerance"
    )
    return model, table


def _build(registry, kind: str, name: str, **options):
    cls = registry.get(kind, name)
    return cls(cls.Config(**options))


def bench_step(table: ReachabilityTable, repeats: int, scans: int) -> None:
    registry = get_registry()
    scene_cls = registry.get("scene", "greenhouse")
    scene = scene_cls(scene_cls.Config())
    from octosplat.sim.scenes import default_intrinsics

    K = default_intrinsics(640, 480)
    occupancy = _build(registry, "occupancy", "semantic_voxels", resolution=0.05)
    gains = {
        "exploration": _build(registry, "gain", "uvc"),
        "exploitation": _build(registry, "gain", "osamcep"),
    }
    truth = scene.ground_truth()
    fruit = np.asarray(truth.points, dtype=np.float64)
    probs = np.tile([0.05, 0.9, 0.05], (len(fruit), 1))
    targets = targets_from_gaussians(fruit, probs)
    T_base = scene.base_waypoints()[0]
    config = SamplerConfig()
    q0 = np.array([0.0, 0.0, np.pi / 2, 0.0, np.pi / 2, 0.0])  # arm raised, camera towards the row side
    current = Viewpoint(
        table.model.camera_pose_world(q0, T_base)[0], kind="current", joints=q0, T_world_base=T_base
    )
    planner = _build(registry, "planner", "graph")
    scanned = 0
    while scanned < scans:
        result = plan_step(occupancy, table, planner, gains, current, T_base, config, targets, K)
        if not result.viewpoints:
            break
        for vp in result.viewpoints[: scans - scanned]:
            frame = scene.observe(K, vp.T_world_cam)
            gt = frame.ground_truth
            frame = frame.with_segmentation(gt.labels, np.ones(gt.labels.shape, np.float32))
            occupancy.integrate(frame)
            current = Viewpoint(vp.T_world_cam, kind="current", joints=vp.joints, T_world_base=T_base)
            scanned += 1
    counts = occupancy.counts() if hasattr(occupancy, "counts") else {}
    print(f"Planning step: greenhouse row 1, waypoint 0, {scanned} scans integrated, map {counts}")
    print(f"  {len(targets)} fruit targets from the ground-truth fruit points")
    for label, name, options in (
        ("utility sum  ", "graph", {"utility": "sum"}),
        ("utility union", "graph", {"utility": "union"}),
        ("greedy       ", "greedy", {}),
    ):
        planner = _build(registry, "planner", name, **options)
        runs = []
        for _ in range(repeats):
            runs.append(plan_step(occupancy, table, planner, gains, current, T_base, config, targets, K))
        total = _median([r.timings["total"] for r in runs])
        names = list(STAGES) + ["gains.exploration", "gains.exploitation"]
        stages = "  ".join(f"{s} {_median([r.timings.get(s, 0.0) for r in runs]) * 1e3:.0f}" for s in names)
        print(_against(f"  {label}: ", total, STEP_TARGET_S))
        print(f"    stages (ms, medians): {stages}")
        print(f"    counts (last run): {runs[-1].counts}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scans", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    parser.add_argument("--skip-step", action="store_true", help="only the FK table")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"{platform.platform()}, {platform.machine()}, torch threads {torch.get_num_threads()}")
    _, table = bench_table(args.repeats)
    if not args.skip_step:
        bench_step(table, args.repeats, args.scans)


if __name__ == "__main__":
    main()
