"""Replay a recorded trajectory under one noise condition and explain the fruit map's errors.

Usage::

    .venv/bin/python benchmarks/diagnose_robustness.py BAG --out DIR [--set KEY=VALUE ...]

Maps ``BAG`` (recorded by ``octosplat run --record`` on the simulator) with ``configs/bench.yaml``
and the overrides, the noise drawn again from the recorded ground truth, then prints the
metrics and :func:`octosplat.eval.semantic_diagnosis.diagnose` as JSON and writes it to
``DIR/diagnosis.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESIMULATE = ["bag.sensor_noise=resimulate", "bag.topics.labels=null", "bag.topics.confidence=null"]


def main(argv: list[str] | None = None) -> int:
    from octosplat.config import load_config
    from octosplat.eval.semantic_diagnosis import diagnose
    from octosplat.io.atomic import write_json
    from octosplat.pipeline.replay import replay

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag")
    ap.add_argument("--out", required=True)
    ap.add_argument("--config", default=str(ROOT / "configs" / "bench.yaml"))
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args(argv)
    config = load_config(args.config, RESIMULATE + args.set)
    found: dict = {}

    def on_mapped(c) -> None:
        found.update(diagnose(c.backbone, c.scene.ground_truth().points, config.eval.threshold))
        found["pruned"] = c.backbone.stats.pruned
        found["added"] = c.backbone.stats.added

    metrics = replay(args.bag, config, args.out, on_mapped=on_mapped)
    keys = ("f1", "precision", "recall", "chamfer_m", "num_gaussians", "count_accuracy", "volume_accuracy")
    result = {"overrides": args.set, "metrics": {k: metrics.get(k) for k in keys}, "diagnosis": found}
    write_json(Path(args.out) / "diagnosis.json", result)
    json.dump(result, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
