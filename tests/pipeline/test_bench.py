"""The bench's protocol, aggregation, targets and report on constructed results (no runs)."""

import pytest

from octosplat.pipeline.bench import COMBINED, CONDITIONS, aggregate, experiments, scene_list
from octosplat.pipeline.bench_report import targets, write_bench_report


def test_scene_list_covers_both_crops_first_and_all_thirty():
    assert scene_list(2) == [(1, 1), (5, 1)]
    full = scene_list(30)
    assert len(set(full)) == 30 and {r for r, _ in full} == set(range(1, 7))
    assert scene_list(99) == full


def test_experiments_record_before_replay_and_cover_the_protocol():
    exps = experiments([(1, 1)], ["sgs", "surfel2d"])
    names = [(e.name, e.condition) for e in exps]
    for cond in CONDITIONS:
        assert ("hybrid", cond) in names and ("octomap_0.01m", cond) in names
    rec = [i for i, e in enumerate(exps) if e.record]
    assert len(rec) == 1 and exps[rec[0]].condition == COMBINED
    replays = [i for i, e in enumerate(exps) if e.kind == "replay"]
    assert replays and min(replays) > rec[0]
    assert {e.name for e in exps if e.kind == "replay"} == {
        "sgs",
        "sgs_rm",
        "sgs_bp",
        "sgs_ours",
        "surfel2d",
        "surfel2d_ours",
    }
    sgs_bp = next(e for e in exps if e.name == "sgs_bp")
    assert "backbone.mixins=[background_pruning]" in sgs_bp.overrides


def _m(f1, chamfer, recall=0.9, gaussians=1000, splat=1.0, total=2.0, count=0.85, volume=0.82):
    return {
        "f1": f1,
        "chamfer_m": chamfer,
        "recall": recall,
        "precision": f1,
        "num_gaussians": gaussians,
        "count_accuracy": count,
        "volume_accuracy": volume,
        "seconds_per_viewpoint": {"splat_mapping": splat, "total": total},
    }


def test_aggregate_means_and_stds_over_scenes():
    agg = aggregate({("sgs", COMBINED): [_m(0.5, 0.1), _m(0.7, 0.3)]})
    e = agg[COMBINED]["sgs"]
    assert e["scenes"] == 2
    assert e["f1"] == pytest.approx([0.6, 0.1])
    assert e["seconds_per_viewpoint"]["total"] == pytest.approx([2.0, 0.0])


def test_targets_are_judged_from_the_numbers(tmp_path):
    results = {
        ("sgs_ours", COMBINED): [_m(0.93, 0.013, recall=0.95, gaussians=300, splat=0.5)],
        ("sgs_rm", COMBINED): [_m(0.90, 0.03)],
        ("sgs_bp", COMBINED): [_m(0.65, 0.03, recall=0.5)],
        ("sgs", COMBINED): [_m(0.78, 0.08, recall=0.78, gaussians=1000, splat=1.0)],
        ("octomap_0.01m", COMBINED): [_m(0.47, 0.1, total=9.0)],
        ("hybrid", COMBINED): [_m(0.93, 0.013, total=2.5, count=0.85, volume=0.7)],
    }
    data = {
        "aggregate": aggregate(results),
        "backbones": ["sgs"],
        "scenes": [{"row": 1, "replica": 1}],
        "runs": [
            {
                "experiment": "hybrid",
                "condition": COMBINED,
                "row": 1,
                "replica": 1,
                "metrics": results[("hybrid", COMBINED)][0],
            }
        ],
    }
    verdict = {claim: ok for claim, ok, _ in targets(data)}
    assert verdict["SGS with both mixins: F1 >= 0.90"] is True
    assert verdict["... and >= 1.8x the 0.01 m semantic-occupancy baseline"] is True
    assert verdict["sgs: both mixins beat vanilla on F1 and Chamfer"] is True
    assert verdict["ablation order: both > robust mapping > vanilla (F1)"] is True
    assert verdict["pruning alone loses recall"] is True
    assert verdict["pruning removes >= 69% of Gaussians"] is True
    assert verdict["... and >= 40% of splat-mapping time"] is True
    assert verdict["hybrid loop >= 3x faster per viewpoint than the 0.01 m baseline"] is True
    assert verdict["fruit count accuracy >= 80%"] is True
    assert verdict["fruit volume accuracy >= 80%"] is False
    report = write_bench_report(tmp_path, data).read_text()
    assert "0.930 ± 0.000 (0.946 ± 0.016)" in report  # ours beside the paper's SGS (Ours) F1
    assert (tmp_path / "figures" / "f1_noise.png").exists()
