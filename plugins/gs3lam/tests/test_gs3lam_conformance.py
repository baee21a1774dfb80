"""The gs3lam backbone against the backbone conformance kit, and the smoke pipeline with it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from octosplat.splat.conformance import BackboneConformance
from octosplat.splat.export import read_ply

ROOT = Path(__file__).resolve().parents[3]


class TestGS3LAMConformance(BackboneConformance):
    backbone_name = "gs3lam"


def test_smoke_pipeline_with_gs3lam_reports_f1(tmp_path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "octosplat.cli",
            "run",
            str(ROOT / "configs" / "smoke.yaml"),
            "--set",
            "backbone.type=gs3lam",
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "type: gs3lam" in (out / "config.yaml").read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert 0.0 <= metrics["f1"] <= 1.0 and metrics["viewpoints"] == 4
    assert metrics["num_gaussians"] > 1000
    raw = read_ply(out / "gaussians.ply")
    assert {"feature_0", "feature_15", "semantic_2"} <= set(raw.dtype.names)
