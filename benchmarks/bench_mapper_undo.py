"""Benchmark: what making each frame's map update undoable costs, against the update itself.

Per toy-scene viewpoint, the occupancy map (``semantic_voxels``) and the splat backbone each run
``begin_update`` (voxel map: pre-images of the blocks in the frame's ray box; backbone: device
copies of the Gaussians, their Adam state and the keyframe list), the update itself
(``integrate``; ``add_frame`` + ``optimize``), the NaN/inf check (``nonfinite_fields``) and
``commit_update``, exactly as :class:`~octosplat.pipeline.mapper.Mapper` does. Medians over the
viewpoints of the update and of the undo overhead (begin + check + commit), and one rollback at
the end. A second table times the backbone's copy and check alone on a store of ``--sizes``
Gaussians (what the overhead grows with). On a shared machine, read the ratios, not the
absolute times, and pass ``--threads 1``: with more torch threads than free cores every small
tensor operation waits a scheduler slice for its other threads.

    python benchmarks/bench_mapper_undo.py
    python benchmarks/bench_mapper_undo.py --viewpoints 8 --width 640 --height 480 --iterations 60
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.plugins import get_registry
from octosplat.splat.toy_scene import toy_frames


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def per_viewpoint(args: argparse.Namespace) -> dict:
    reg = get_registry()
    cfg = reg.get("backbone", args.backbone).Config(iterations=args.iterations, downscale=args.downscale)
    bb = reg.build("backbone", cfg)
    occ = SemanticVoxelMap(SemanticVoxelConfig(resolution=args.resolution))
    rows = []
    frames = toy_frames(args.viewpoints, args.width, args.height, seed=0, depth_noise=0.01)
    for frame in frames:
        r = {}
        r["occ_begin"] = _timed(occ.begin_update)
        r["occ_update"] = _timed(lambda f=frame: occ.integrate(f))
        r["occ_check"] = _timed(occ.nonfinite_fields)
        r["occ_commit"] = _timed(occ.commit_update)
        r["splat_begin"] = _timed(bb.begin_update)
        r["splat_update"] = _timed(lambda f=frame: (bb.add_frame(f), bb.optimize()))
        r["splat_check"] = _timed(bb.nonfinite_fields)
        r["splat_commit"] = _timed(bb.commit_update)
        rows.append(r)
    occ.begin_update()
    occ.integrate(frames[0])
    bb.begin_update()
    bb.add_frame(frames[0])
    bb.optimize()
    rollback = {"occ": _timed(occ.rollback_update), "splat": _timed(bb.rollback_update)}

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rows[1:] or rows)  # the first frame builds the maps

    out = {}
    for part in ("occ", "splat"):
        overhead = med(f"{part}_begin") + med(f"{part}_check") + med(f"{part}_commit")
        out[part] = {
            "update_ms": round(1e3 * med(f"{part}_update"), 3),
            "begin_ms": round(1e3 * med(f"{part}_begin"), 3),
            "check_ms": round(1e3 * med(f"{part}_check"), 3),
            "commit_ms": round(1e3 * med(f"{part}_commit"), 3),
            "overhead_ms": round(1e3 * overhead, 3),
            "overhead_fraction": round(overhead / med(f"{part}_update"), 5),
            "rollback_ms": round(1e3 * rollback[part], 3),
        }
    out["gaussians"] = bb.num_gaussians
    out["voxel_blocks"] = occ.grid.count
    return out


def store_copy(args: argparse.Namespace) -> list[dict]:
    reg = get_registry()
    bb = reg.build("backbone", reg.get("backbone", args.backbone).Config(downscale=args.downscale))
    frame = toy_frames(1, args.width, args.height, seed=0)[0]
    bb.add_frame(frame)
    base = {k: v.detach() for k, v in bb.store.state_dict()["fields"].items()}
    results = []
    for n in args.sizes:
        reps = -(-n // len(base["means"]))
        rows = {k: v.repeat((reps,) + (1,) * (v.ndim - 1))[:n] for k, v in base.items()}
        bb.store.remove(torch.ones(len(bb.store), dtype=torch.bool))
        bb.store.add(rows)
        loss = sum(bb.store[name].float().square().sum() for name in bb.store.parameter_names)
        loss.backward()
        bb.store.step()  # Adam moments exist, as after a mapping step
        bb.store.zero_grad()
        begin = [_timed(bb.begin_update) for _ in range(args.repeats)]
        check = [_timed(bb.nonfinite_fields) for _ in range(args.repeats)]
        bb.commit_update()
        results.append(
            {
                "gaussians": n,
                "begin_ms": round(1e3 * statistics.median(begin), 3),
                "check_ms": round(1e3 * statistics.median(check), 3),
                "store_mb": round(sum(bb.store.nbytes().values()) / 2**20, 1),
            }
        )
    return results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backbone", default="sgs")
    p.add_argument("--viewpoints", type=int, default=6)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--downscale", type=int, default=1)
    p.add_argument("--iterations", type=int, default=15)
    p.add_argument("--resolution", type=float, default=0.05)
    p.add_argument("--sizes", type=lambda s: [int(v) for v in s.split(",")], default=[100_000, 300_000])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default).")
    p.add_argument("--json", default=None, help="Also write the results here.")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    result = {
        "per_viewpoint": per_viewpoint(args),
        "store_copy": store_copy(args),
        "torch_threads": torch.get_num_threads(),
    }
    print(json.dumps(result, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
