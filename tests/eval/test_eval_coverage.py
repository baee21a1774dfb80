"""Viewpoints-to-coverage: the metric on constructed curves, and the curve of a real smoke run."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from octosplat.core.errors import ConfigError, ValidationError
from octosplat.eval.coverage import coverage_curve, fruit_coverage, viewpoints_to_coverage

SMOKE = Path(__file__).resolve().parents[2] / "configs" / "smoke.yaml"


def test_coverage_counts_truth_points_strictly_within_the_threshold():
    truth = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    pred = np.array([[0.005, 0, 0], [1.0, 0.0099, 0], [2.0, 0, 0.01], [np.nan, 0, 0]])
    assert fruit_coverage(pred, truth, 0.01) == pytest.approx(0.5)  # 2.0 sits exactly at 1 cm: out
    assert fruit_coverage(pred, truth, 0.02) == pytest.approx(0.75)
    assert fruit_coverage(np.zeros((0, 3)), truth, 0.01) == 0.0
    assert fruit_coverage(pred, np.zeros((0, 3)), 0.01) == 0.0
    with pytest.raises(ValidationError, match="eval.threshold"):
        fruit_coverage(pred, truth, 0.0)


def test_viewpoints_to_coverage_is_the_first_count_reaching_80_percent_of_the_final_value():
    # final 0.8, so the goal is 0.64: reached at the 4th viewpoint (0.70), not the 3rd (0.50)
    assert viewpoints_to_coverage([0.0, 0.1, 0.5, 0.7, 0.75, 0.8]) == 4
    assert viewpoints_to_coverage([0.0, 0.1, 0.5, 0.7, 0.75, 0.8], fraction=0.5) == 3
    assert viewpoints_to_coverage([0.4, 0.5]) == 1  # 0.4 is exactly 80% of 0.5
    assert viewpoints_to_coverage([0.9, 0.2, 0.95]) == 1  # a later dip does not matter
    assert viewpoints_to_coverage([0.1, 0.3]) == 2  # the last value always reaches its share
    assert viewpoints_to_coverage([]) is None
    assert viewpoints_to_coverage([0.0, 0.0]) is None  # no fruit covered: never


def test_viewpoints_to_coverage_rejects_bad_curves_and_fractions():
    for bad in ([0.2, float("nan")], [0.2, 1.5], [0.2, True]):
        with pytest.raises(ValidationError, match="coverage_curve"):
            viewpoints_to_coverage(bad)
    for bad in (0.0, 1.2, True):
        with pytest.raises(ValidationError, match="fraction"):
            viewpoints_to_coverage([0.5], fraction=bad)


def test_the_curve_comes_from_every_timings_row_or_not_at_all():
    assert coverage_curve([{"coverage": 0.1}, {"coverage": "0.25"}]) == [0.1, 0.25]
    assert coverage_curve([{"coverage": 0.1}, {"total_s": 1.0}]) is None
    assert coverage_curve([]) is None


def test_coverage_curve_needs_ground_truth_in_the_config():
    from octosplat.config import load_config

    with pytest.raises(ConfigError, match="coverage_curve"):
        load_config(SMOKE, ["eval.coverage_curve=true", "eval.enabled=false"])
    assert load_config(SMOKE).eval.coverage_curve is False


def test_a_smoke_run_records_its_coverage_curve_and_ends_at_its_recall(tmp_path):
    from octosplat.config import load_config
    from octosplat.pipeline.run import run

    cfg = load_config(SMOKE, ["eval.coverage_curve=true", "eval.novel_views=0", "output.report=false"])
    m = run(cfg, tmp_path / "run", progress=False)
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    curve = saved["coverage_curve"]
    assert len(curve) == m["viewpoints"] == 4
    assert all(0.0 <= v <= 1.0 for v in curve) and curve[-1] > 0
    assert curve[-1] == pytest.approx(saved["recall"], abs=1e-6)  # the last value is the run's recall
    assert saved["viewpoints_to_coverage"] == viewpoints_to_coverage(curve)
    assert 1 <= saved["viewpoints_to_coverage"] <= 4
    with open(tmp_path / "run" / "timings.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["coverage"]) for r in rows] == pytest.approx(curve)
