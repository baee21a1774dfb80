"""``octosplat bench``: the paper's tables on the embedded benchmark, ours beside the paper's.

Two protocols:

* ``active`` (the paper's): per scene, the hybrid loop (SGS + robust mapping + background
  pruning) runs actively in each of the four noise conditions and records its observations under
  combined noise; every backbone variant is then mapped offline on that recording (vanilla,
  robust mapping only, background pruning only, both), and the semantic-occupancy baselines
  (0.01 m, 0.015 m on semantic_voxels; under combined noise also 0.01 m on OctoMap itself, the
  paper's baseline, ``octomap_plugin_0.01m``) run their own active loops, as does the hybrid loop
  with the greedy next-best-view planner (paired with the graph planner on F1 and
  viewpoints-to-coverage).
* ``fixed``: per scene, one trajectory is recorded once by the hybrid loop under combined noise,
  with the simulator's ground truth (true labels and instances, noise-free depth and colour, the
  stuff mask, frame indices). Every noise condition and mixin set, and the 0.01 m occupancy
  baseline, is then mapped offline on exactly those poses, the noise drawn again at replay time
  as the live simulator draws it (``bag.sensor_noise: resimulate``). Conditions differ only in
  what they are meant to differ in, so per-scene paired differences measure the method, not
  planner luck; the replay of the recorded condition reproduces the live run.

Each experiment runs in its own process (clean peak memory) and writes an ordinary run folder;
finished experiments are reused, so an interrupted bench continues where it stopped. They run
one at a time, several at once, or on a Ray cluster (:mod:`octosplat.pipeline.bench_exec`).
"""

from __future__ import annotations

import logging
import math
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
FIXED_VARIANTS = {
    "_ours_adam": ["backbone.lr.semantics=2.5e-3"],
}
"""Extra overrides of fixed-protocol variants: ``_ours_adam`` is the method with plain Adam semantic
steps at SGS-SLAM's rate (this project's earlier default), paired against today's on the same
frames (docs/robustness.md)."""
ADAM_MIXINS = "[{type: robust_mapping, evidence_steps: false}, background_pruning]"
PROTOCOLS = ("active", "fixed")
RESIMULATE = ["bag.sensor_noise=resimulate", "bag.topics.labels=null", "bag.topics.confidence=null"]
"""Replay overrides of the fixed protocol: colour, depth and labels drawn again from ground truth."""
COVERAGE = "eval.coverage_curve=true"
"""Records the coverage curve (viewpoints-to-coverage) of the runs the planners are compared on."""
GREEDY = ["planner.type=greedy", "planner.k_exec=1", COVERAGE]
"""``hybrid_greedy``: the classic next-best view (one viewpoint per plan) instead of the graph
planner, measured like ``hybrid`` under combined noise."""
RECON = ("chamfer_m", "precision", "recall", "f1")
VIEWS = ("psnr", "ssim", "depth_l1_m", "miou")


def scene_list(n: int) -> list[tuple[int, int]]:
    """The first ``n`` of the 30 scenes (row 1-6 x replica 1-5), rows interleaved so that a
    small ``n`` still covers both crops."""
    order = [(row, rep) for rep in range(1, 6) for row in (1, 5, 2, 6, 3, 4)]
    return order[: max(0, min(n, len(order)))]


def scene_name(scene: tuple[int, int]) -> str:
    """``row{R}_rep{K}``, the folder and pairing key of a scene."""
    return f"row{scene[0]}_rep{scene[1]}"


@dataclass
class Experiment:
    """One run folder of the bench.

    Attributes:
        name: the method (``hybrid``, ``sgs_ours``, ``octomap_0.01m``, ...).
        condition: the noise condition (a key of :data:`CONDITIONS`).
        scene: (row, replica).
        kind: ``run`` (active loop) or ``replay`` (offline on the scene's recording).
        config: the config file, in the bench's config folder.
        overrides: ``--set`` values.
        record: record the observations (the recording the scene's replays map).
        protocol: ``active`` (recording per condition folder) or ``fixed`` (one per scene).
    """

    name: str
    condition: str
    scene: tuple[int, int]
    kind: str = "run"
    config: str = "bench.yaml"
    overrides: list[str] = field(default_factory=list)
    record: bool = False
    protocol: str = "active"

    @property
    def key(self) -> str:
        """``name@condition``, the experiment's key in paired comparisons."""
        return f"{self.name}@{self.condition}"

    def folder(self, root: Path) -> Path:
        return root / scene_name(self.scene) / self.condition.replace("/", "-") / self.name

    def bag(self, root: Path) -> Path:
        """The recording this experiment writes (``record``) or replays."""
        if self.protocol == "fixed":
            return root / scene_name(self.scene) / "recording.bag"
        return self.folder(root).parent / "hybrid.bag"


def experiments(scenes: list[tuple[int, int]], backbones: list[str]) -> list[Experiment]:
    """Every experiment of the bench, in the order they run (recordings before their replays).

    Under combined noise the hybrid loop runs with the ``graph`` planner (``hybrid``, the
    recording) and with the ``greedy`` next-best view (``hybrid_greedy``, one viewpoint per plan),
    both recording their coverage curve, so the two planners pair per scene on F1 and on
    viewpoints-to-coverage (:data:`~octosplat.pipeline.bench_paired.ACTIVE_COMPARISONS`).
    """
    out: list[Experiment] = []
    for sc in scenes:
        scene_set = [f"scene.row={sc[0]}", f"scene.replica={sc[1]}"]
        for cond, cond_set in CONDITIONS.items():
            coverage = [COVERAGE] if cond == COMBINED else []
            out.append(
                Experiment(
                    "hybrid", cond, sc, overrides=scene_set + cond_set + coverage, record=cond == COMBINED
                )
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
        out.append(
            Experiment(
                "octomap_plugin_0.01m",
                COMBINED,
                sc,
                config="bench_octomap_plugin_0.01.yaml",
                overrides=scene_set + CONDITIONS[COMBINED],
            )
        )
        out.append(
            Experiment("hybrid_greedy", COMBINED, sc, overrides=scene_set + CONDITIONS[COMBINED] + GREEDY)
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


def experiments_fixed(scenes: list[tuple[int, int]], backbones: list[str]) -> list[Experiment]:
    """Every experiment of the fixed-trajectory protocol, recordings first.

    Per scene: the recording (the hybrid loop live under combined noise); SGS with both mixins in
    every condition; under combined noise the full ablation (vanilla, robust mapping, background
    pruning) and every other backbone vanilla and with both mixins; the 0.01 m occupancy baseline
    in every condition, all replayed on the recording.
    """
    recordings, replays = [], []
    for sc in scenes:
        scene_set = [f"scene.row={sc[0]}", f"scene.replica={sc[1]}"]
        recordings.append(
            Experiment(
                "hybrid",
                COMBINED,
                sc,
                overrides=scene_set + CONDITIONS[COMBINED],
                record=True,
                protocol="fixed",
            )
        )
        for cond, cond_set in CONDITIONS.items():
            variants = {"sgs": {"_ours": MIXINS["_ours"]}}
            if cond == COMBINED:
                variants = {
                    b: dict(MIXINS) if b == "sgs" else {"": "[]", "_ours": MIXINS["_ours"]} for b in backbones
                }
            if cond in ("seg/none", "none/none"):
                variants["sgs"]["_ours_adam"] = ADAM_MIXINS
            for b, suffixes in variants.items():
                for suffix, mixins in suffixes.items():
                    replays.append(
                        Experiment(
                            f"{b}{suffix}",
                            cond,
                            sc,
                            kind="replay",
                            overrides=scene_set
                            + cond_set
                            + RESIMULATE
                            + [f"backbone.type={b}", f"backbone.mixins={mixins}"]
                            + FIXED_VARIANTS.get(suffix, []),
                            protocol="fixed",
                        )
                    )
            replays.append(
                Experiment(
                    "octomap_0.01m",
                    cond,
                    sc,
                    kind="replay",
                    config="bench_octomap_0.01.yaml",
                    overrides=scene_set + cond_set + RESIMULATE,
                    protocol="fixed",
                )
            )
    return recordings + replays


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


def parse_scenes(text: str) -> list[tuple[int, int]]:
    """Scenes from ``"2-6"`` (rows, replica 1), ``"2:1,5:3"`` (row:replica) or a mix.

    Raises:
        ValidationError: naming ``--scene`` for a malformed entry or one outside rows 1-6 and
            replicas 1-5.
    """
    from octosplat.core.errors import ValidationError

    out: list[tuple[int, int]] = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        try:
            if ":" in part:
                row, rep = (int(x) for x in part.split(":"))
                items = [(row, rep)]
            elif "-" in part:
                lo, hi = (int(x) for x in part.split("-"))
                items = [(r, 1) for r in range(lo, hi + 1)]
            else:
                items = [(int(part), 1)]
        except ValueError:
            raise ValidationError("--scene", part, "ROW, ROW-ROW or ROW:REPLICA") from None
        for row, rep in items:
            if not (1 <= row <= 6 and 1 <= rep <= 5):
                raise ValidationError("--scene", part, "rows 1-6 and replicas 1-5")
            if (row, rep) not in out:
                out.append((row, rep))
    return out


def bench(
    out_dir: str | Path = "runs/bench",
    scenes: int | list[tuple[int, int]] = 1,
    configs: str | Path | None = None,
    timeout: float | None = None,
    protocol: str = "active",
    workers: int = 1,
    executor: str = "serial",
    address: str | None = None,
    only: list[str] | None = None,
) -> dict:
    """Run (or continue) the bench and write ``bench.json`` and ``report.md``; returns bench.json.

    Args:
        out_dir: the bench folder (finished experiments in it are reused).
        scenes: the first N of :func:`scene_list`, or explicit (row, replica) pairs.
        configs: folder with bench.yaml and bench_octomap_*.yaml (default: configs/).
        timeout: seconds allowed per experiment.
        protocol: ``active`` or ``fixed`` (see the module docstring).
        workers: experiments at once on this machine (``serial`` executor).
        executor: ``serial`` (this machine) or ``ray`` (a Ray cluster, no shared filesystem
            needed; see :mod:`octosplat.pipeline.bench_exec`).
        address: the Ray cluster to join (``auto``, ``HOST:PORT``); None starts a local one.
        only: run only these experiments (``name@condition`` keys) besides the recordings.
    """
    from octosplat.core.errors import ValidationError
    from octosplat.pipeline.bench_exec import check_executor, run_plan
    from octosplat.pipeline.bench_paired import ACTIVE_COMPARISONS, paired_results, reproduction
    from octosplat.pipeline.bench_report import write_bench_report
    from octosplat.pipeline.provenance import provenance
    from octosplat.plugins import get_registry

    if protocol not in PROTOCOLS:
        raise ValidationError("--protocol", protocol, " or ".join(PROTOCOLS))
    check_executor(executor, workers, address)
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    cfg_dir = Path(configs) if configs else ROOT_CONFIGS
    backbones = [b for b in ("sgs", "surfel2d", "gs3lam") if b in get_registry().names("backbone")]
    chosen = scene_list(scenes) if isinstance(scenes, int) else list(scenes)
    plan = experiments_fixed(chosen, backbones) if protocol == "fixed" else experiments(chosen, backbones)
    if only:
        plan = [e for e in plan if e.record or e.key in set(only)]
    ran = run_plan(plan, root, cfg_dir, timeout, executor=executor, workers=workers, address=address)
    results: dict[tuple[str, str], list[dict]] = {}
    per_scene: list[dict] = []
    for exp, m in ran.finished:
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
        "protocol": protocol,
        "scenes": [{"row": r, "replica": k} for r, k in chosen],
        "backbones": backbones,
        "provenance": provenance(),
        "aggregate": aggregate(results),
        "runs": per_scene,
        "failed": ran.failed,
    }
    if protocol == "fixed":
        data["paired"] = paired_results(per_scene)
        data["reproduction_f1"] = reproduction(per_scene)
    else:
        data["paired"] = paired_results(per_scene, ACTIVE_COMPARISONS)
    write_json(root / "bench.json", data)
    write_bench_report(root, data)
    return data
