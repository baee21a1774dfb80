"""benchmarks/bench_loop_baseline.py: the three loops' configs, the timing of a loop, the summary,
the ratios and the target's verdict."""

import importlib.util
import sys
from pathlib import Path

import pytest

from octosplat.occupancy import SemanticVoxelConfig
from octosplat.occupancy.octomap_map import OctoMapConfig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location(
        "bench_loop_baseline", ROOT / "benchmarks" / "bench_loop_baseline.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_the_three_loops_share_scene_and_mission_and_differ_in_the_map(bench):
    overrides = bench.loop_overrides([0, 2], 1, ["scene.row=5"])
    assert overrides[:2] == ["mission.viewpoints_per_waypoint=1", "output.progress=false"]
    loops = {name: cfg for name, _, cfg in bench.load_loop_configs(ROOT / "configs", overrides)}
    assert list(loops) == ["hybrid", "octomap_plugin_0.01m", "octomap_0.01m"]
    for cfg in loops.values():
        assert cfg.mission.waypoints == [0, 2] and cfg.mission.viewpoints_per_waypoint == 1
        assert (cfg.scene.row, cfg.scene.replica, cfg.scene.seed) == (5, 1, 0)
        assert cfg.camera == loops["hybrid"].camera and cfg.segmenter == loops["hybrid"].segmenter
        assert cfg.planner == loops["hybrid"].planner and cfg.sampler == loops["hybrid"].sampler
    hybrid, octomap, voxels = loops.values()
    assert (hybrid.occupancy.type, hybrid.occupancy.resolution, hybrid.backbone.type) == (
        "semantic_voxels",
        0.05,
        "sgs",
    )
    assert (octomap.occupancy.type, octomap.occupancy.resolution, octomap.backbone) == ("octomap", 0.01, None)
    assert (voxels.occupancy.type, voxels.occupancy.resolution, voxels.backbone) == (
        "semantic_voxels",
        0.01,
        None,
    )


def test_the_octomap_loop_carries_the_semantic_sensor_model_over(bench):
    """The plugin configs spell out OctoMapConfig.matched_to's numbers; they must not drift."""
    from octosplat.config import load_config

    matched = OctoMapConfig.matched_to(SemanticVoxelConfig(resolution=0.01))
    for file in ("bench_octomap_plugin_0.01.yaml", "baseline_octomap_plugin_0.01.yaml"):
        occ = load_config(ROOT / "configs" / file).occupancy
        for field in (
            "resolution",
            "max_range",
            "prob_hit",
            "prob_miss",
            "clamp_min",
            "clamp_max",
            "psi",
            "phi",
        ):
            assert getattr(occ, field) == pytest.approx(getattr(matched, field), rel=1e-12), (file, field)
        assert occ.class_clamp_min == matched.class_clamp_min and occ.kernel == "native"


def times(bench, name, cpu, wall, planning):
    t = bench.LoopTimes(name, f"{name}.yaml", wall=list(wall), cpu=list(cpu), occupancy="x 0.01 m")
    t.phases = {p: [0.0] * len(cpu) for p in bench.PHASES}
    t.phases["planning"] = list(planning)
    return t


def test_summary_ratios_and_the_targets_verdict(bench):
    results = {
        "hybrid": bench.summary(times(bench, "hybrid", [2.0, 4.0, 3.0], [5.0, 9.0, 7.0], [1.0, 0.0, 0.0])),
        "octomap_plugin_0.01m": bench.summary(
            times(bench, "om", [4.0, 6.0, 20.0], [8.0, 9.0, 30.0], [9.0, 0, 0])
        ),
        "octomap_0.01m": bench.summary(times(bench, "sv", [1.0, 2.0], [2.0, 3.0], [0.5, 0.5])),
    }
    h = results["hybrid"]
    assert h["viewpoints"] == 3 and h["cpu"] == {"median": 3.0, "mean": 3.0}
    assert h["wall"] == {"median": 7.0, "mean": 7.0} and h["phases"]["planning"]["mean"] == pytest.approx(
        1 / 3
    )
    c = bench.comparisons(results)
    om = c["octomap_plugin_0.01m"]
    assert om["cpu_median"] == pytest.approx(0.5) and om["cpu_mean"] == pytest.approx(0.3)
    assert om["wall_median"] == pytest.approx(7 / 9) and om["met"] is True and om["target"] == 1.0
    sv = c["octomap_0.01m"]
    assert sv["cpu_median"] == pytest.approx(2.0) and "met" not in sv  # reported, no target
    text = bench.report(results, c)
    assert "hybrid / octomap_plugin_0.01m:" in text and "target <= 1.0x on median cpu: met" in text
    assert "hybrid / octomap_0.01m:" in text and text.count("target") == 1
    slower = dict(results, hybrid=bench.summary(times(bench, "h", [7.0], [5.0], [0.0])))
    assert bench.comparisons(slower)["octomap_plugin_0.01m"]["met"] is False  # 7.0 against a median of 6.0
    assert "target <= 1.0x on median cpu: not met" in bench.report(slower, bench.comparisons(slower))
    missing = bench.comparisons({"hybrid": results["hybrid"]})
    assert missing == {}
    empty = bench.summary(times(bench, "none", [], [], []))
    assert empty["cpu"]["median"] is None
    assert (
        bench.comparisons({"hybrid": empty, "octomap_plugin_0.01m": results["octomap_plugin_0.01m"]})[
            "octomap_plugin_0.01m"
        ]["met"]
        is None
    )


def test_a_loop_is_timed_viewpoint_by_viewpoint(bench, tmp_path):
    from octosplat.config import load_config

    overrides = bench.loop_overrides([0], 2, ["occupancy.type=octomap", "backbone=null"])
    config = load_config(ROOT / "configs" / "smoke.yaml", overrides)
    t = bench.measure_loop("octomap", "smoke.yaml", config, tmp_path)
    assert t.viewpoints == 2 and t.occupancy == "octomap 0.05 m"
    assert all(c > 0 for c in t.cpu) and all(w > 0 for w in t.wall)
    assert set(t.phases) == set(bench.PHASES) and all(len(v) == 2 for v in t.phases.values())
    assert t.phases["planning"][0] > 0 and t.phases["occupancy_mapping"][1] > 0
    for i in range(2):  # the steps' wall time holds the viewpoint's phases
        assert t.wall[i] >= 0.95 * t.phases["total"][i]
