"""``octosplat bench``: the paper's tables on the embedded benchmark, ours beside the paper's.

Protocol (the paper's): per scene, the hybrid loop (SGS + robust mapping + background pruning)
runs actively in each of the four noise conditions and records its observations under combined
noise; every backbone variant is then mapped offline on that recording (vanilla, robust
mapping only, background pruning only, both), and the semantic-occupancy baselines (0.01 m,
0.015 m) run their own active loops. Each experiment runs in its own process (clean peak
memory) and writes an ordinary run folder; finished experiments are reused, so an interrupted
bench continues where it stopped.
"""

from __future__ import annotations

import json
import logging
import math
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.io.atomic import write_json

log = logging.getLogger(__name__)

ROOT_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
CONDITIONS: dict[str, list[str]] = {
    "none/none": ["segmenter.type=oracle", "scene.depth_noise.enabled=false"],
    "none/depth": ["segmenter.type=oracle", "scene.depth_noise.enabled=true"],
    "seg/none": ["segmenter.type=noisy_oracle", "scene.depth_noise.enabled=false"],
    "seg/depth": ["segmenter.type=noisy_oracle", "scene.depth_noise.enabled=true"],
}
"""Segmentation noise / depth noise, as the paper's robustness study names them."""
COMBINED = "seg/depth"
MIXINS = {
    "": "[]",
    "_rm": "[robust_mapping]",
    "_bp": "[background_pruning]",
    "_ours": "[robust_mapping,background_pruning]",
}
RECON = ("chamfer_m", "precision", "recall", "f1")
VIEWS = ("psnr", "ssim", "depth_l1_m", "miou")


def scene_list(n: int) -> list[tuple[int, int]]:
    """The first ``n`` of the 30 scenes (row 1-6 x replica 1-5), rows interleaved so that a
    small ``n`` still covers both crops."""
    order = [(row, rep) for rep in range(1, 6) for row in (1, 5, 2, 6, 3, 4)]
    return order[: max(0, min(n, len(order)))]


@dataclass
class Experiment:
    """One run folder of the bench."""

    name: str
    condition: str
    scene: tuple[int, int]
    kind: str = "run"  # "run" (active loop) or "replay" (offline on the hybrid recording)
    config: str = "bench.yaml"
    overrides: list[str] = field(default_factory=list)
    record: bool = False

    def folder(self, root: Path) -> Path:
        row, rep = self.scene
        return root / f"row{row}_rep{rep}" / self.condition.replace("/", "-") / self.name


def experiments(scenes: list[tuple[int, int]], backbones: list[str]) -> list[Experiment]:
    """Every experiment of the bench, in the order they run (recordings before their replays)."""
    out: list[Experiment] = []
    for sc in scenes:
        scene_set = [f"scene.row={sc[0]}", f"scene.replica={sc[1]}"]
        for cond, cond_set in CONDITIONS.items():
            out.append(
                Experiment("hybrid", cond, sc, overrides=scene_set + cond_set, record=cond == COMBINED)
            )
            out.append(
                Experiment(
                    "octomap_0.01m",
                    cond,
                    sc,
                    config="bench_octomap_0.01.yaml",
                    overrides=scene_set + cond_set,
                )
            )
        out.append(
            Experiment(
                "octomap_0.015m",
                COMBINED,
                sc,
                config="bench_octomap_0.015.yaml",
                overrides=scene_set + CONDITIONS[COMBINED],
            )
        )
        for b in backbones:
            suffixes = MIXINS if b == "sgs" else {"": "[]", "_ours": MIXINS["_ours"]}
            for suffix, mixins in suffixes.items():
                out.append(
                    Experiment(
                        f"{b}{suffix}",
                        COMBINED,
                        sc,
                        kind="replay",
                        overrides=scene_set
                        + CONDITIONS[COMBINED]
                        + [f"backbone.type={b}", f"backbone.mixins={mixins}"],
                    )
                )
    return out


def _run_one(exp: Experiment, root: Path, configs: Path, timeout: float | None) -> dict | None:
    folder = exp.folder(root)
    metrics_file = folder / "metrics.json"
    if metrics_file.exists():
        return json.loads(metrics_file.read_text())
    if folder.exists():  # an interrupted experiment: start it over
        import shutil

        shutil.rmtree(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    bag = exp.folder(root).parent / "hybrid.bag"
    sets = [a for o in exp.overrides for a in ("--set", o)]
    cli = [sys.executable, "-m", "octosplat.cli"]
    if exp.kind == "run":
        cmd = cli + ["run", str(configs / exp.config), "--out", str(folder), "--no-progress"] + sets
        if exp.record:
            if bag.exists():
                import shutil

                shutil.rmtree(bag)
            cmd += ["--record", str(bag)]
    else:
        if not bag.exists():
            log.warning("%s: no recording to replay at %s", exp.name, bag)
            return None
        cmd = cli + ["replay", str(bag), "--config", str(configs / exp.config), "--out", str(folder)] + sets
    log.info("bench: %s %s row %d rep %d", exp.name, exp.condition, *exp.scene)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        log.warning("%s timed out", folder)
        return None
    if r.returncode != 0 or not metrics_file.exists():
        tail = (r.stderr or r.stdout).strip().splitlines()[-5:]
        log.warning("%s failed (exit %d): %s", folder, r.returncode, " | ".join(tail))
        return None
    return json.loads(metrics_file.read_text())


def _stats(values: list[Any]) -> list[float] | None:
    v = [float(x) for x in values if isinstance(x, (int, float)) and math.isfinite(float(x))]
    if not v:
        return None
    return [float(np.mean(v)), float(np.std(v))]


def aggregate(results: dict[tuple[str, str], list[dict]]) -> dict[str, dict[str, dict[str, Any]]]:
    """condition -> experiment -> metric -> [mean, std] over scenes."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for (name, cond), runs in results.items():
        keys = set().union(*(r.keys() for r in runs)) if runs else set()
        entry: dict[str, Any] = {"scenes": len(runs)}
        for k in sorted(keys):
            if k == "seconds_per_viewpoint":
                phases = set().union(*(r[k].keys() for r in runs if isinstance(r.get(k), dict)))
                entry[k] = {
                    p: _stats([r[k].get(p) for r in runs if isinstance(r.get(k), dict)]) for p in phases
                }
            else:
                s = _stats([r.get(k) for r in runs])
                if s is not None:
                    entry[k] = s
        out.setdefault(cond, {})[name] = entry
    return out


def bench(
    out_dir: str | Path = "runs/bench",
    scenes: int = 1,
    configs: str | Path | None = None,
    timeout: float | None = None,
) -> dict:
    """Run (or continue) the bench and write ``bench.json`` and ``report.md``; returns bench.json."""
    from octosplat.pipeline.bench_report import write_bench_report
    from octosplat.plugins import get_registry

    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    cfg_dir = Path(configs) if configs else ROOT_CONFIGS
    backbones = [b for b in ("sgs", "surfel2d", "gs3lam") if b in get_registry().names("backbone")]
    chosen = scene_list(scenes)
    results: dict[tuple[str, str], list[dict]] = {}
    per_scene: list[dict] = []
    for exp in experiments(chosen, backbones):
        m = _run_one(exp, root, cfg_dir, timeout)
        if m is None:
            continue
        results.setdefault((exp.name, exp.condition), []).append(m)
        per_scene.append(
            {
                "experiment": exp.name,
                "condition": exp.condition,
                "row": exp.scene[0],
                "replica": exp.scene[1],
                "metrics": m,
            }
        )
    data = {
        "scenes": [{"row": r, "replica": k} for r, k in chosen],
        "backbones": backbones,
        "aggregate": aggregate(results),
        "runs": per_scene,
    }
    write_json(root / "bench.json", data)
    write_bench_report(root, data)
    return data
