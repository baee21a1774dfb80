"""benchmarks/bench_scale.py: the mission's overrides per row count, the summary per row, the ratios
against one row and the targets' verdicts."""

import argparse
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_scale", ROOT / "benchmarks" / "bench_scale.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def result(rows, cpu, wall, row, rss):
    return {
        "rows": rows,
        "cpu": list(cpu),
        "wall": list(wall),
        "row": list(row),
        "gaussians": {str(r): 100 * r for r in set(row)},
        "peak_rss_mb": rss,
        "rss_after_build_mb": rss / 2,
        "build_s": 1.0,
    }


def test_the_mission_covers_the_first_rows_and_the_callers_settings_come_last(bench):
    args = argparse.Namespace(
        waypoints=[0, 2], viewpoints=1, size=[64, 48], iterations=3, overrides=["scene.seed=4"]
    )
    out = bench.overrides(2, args)
    assert out[:3] == ["mission.rows=[1,2]", "mission.waypoints=[0,2]", "mission.viewpoints_per_waypoint=1"]
    assert "camera.width=64" in out and "backbone.iterations=3" in out and out[-1] == "scene.seed=4"


def test_summary_per_row_ratios_against_one_row_and_the_verdicts(bench):
    one = bench.summary(result(1, [2.0, 4.0, 3.0], [3.0, 5.0, 4.0], [1, 1, 1], 1000.0))
    assert (one["viewpoints"], one["cpu"], one["wall_mean"]) == (3, 3.0, 4.0)
    assert one["per_row"] == {"1": {"viewpoints": 3, "cpu": 3.0, "wall": 4.0, "gaussians": 100}}
    two = bench.summary(result(2, [3.0, 3.2, 3.1, 9.0], [4.0, 4.0, 4.0, 4.0], [1, 1, 2, 2], 1050.0))
    assert two["cpu"] == pytest.approx(3.15) and two["per_row"]["2"]["cpu"] == pytest.approx(6.05)
    c = bench.comparisons([one, two])
    assert c["time"]["2"]["cpu"] == pytest.approx(1.05) and c["time"]["2"]["wall"] == pytest.approx(1.0)
    assert c["time_met_cpu"] is True and c["rss"] == {"rows": 2, "ratio": pytest.approx(1.05)}
    assert c["rss_met"] is True
    text = bench.report([one, two], c)
    assert "time per viewpoint, 2 rows / 1 row: cpu 1.050x" in text
    assert "target: within 10% on median cpu: met" in text and "target <= 1.1x: met" in text
    slow = bench.summary(result(4, [4.0], [4.0], [3], 2000.0))
    c = bench.comparisons([one, slow])
    assert c["time_met_cpu"] is False and c["rss_met"] is False
    assert "within 10% on median cpu: not met" in bench.report([one, slow], c)
    assert bench.comparisons([two]) == {}
    empty = bench.summary(result(1, [], [], [], 1000.0))
    assert empty["cpu"] is None and "      -" in bench.report([empty], {})
