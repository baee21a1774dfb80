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
    plugin = [e for e in exps if e.name == "octomap_plugin_0.01m"]
    assert [(e.condition, e.kind, e.config) for e in plugin] == [
        (COMBINED, "run", "bench_octomap_plugin_0.01.yaml")
    ]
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


def test_active_protocol_runs_greedy_beside_graph_and_measures_both_alike():
    from octosplat.config import load_config
    from octosplat.pipeline.bench import ROOT_CONFIGS

    exps = experiments([(1, 1), (5, 1)], ["sgs"])
    for sc in [(1, 1), (5, 1)]:
        greedy = [e for e in exps if e.name == "hybrid_greedy" and e.scene == sc]
        assert len(greedy) == 1 and greedy[0].condition == COMBINED and greedy[0].kind == "run"
        assert not greedy[0].record
        graph = next(e for e in exps if e.key == f"hybrid@{COMBINED}" and e.scene == sc)
        for e in (graph, greedy[0]):
            assert "eval.coverage_curve=true" in e.overrides
        assert set(greedy[0].overrides) - set(graph.overrides) == {"planner.type=greedy", "planner.k_exec=1"}
        cfg = load_config(ROOT_CONFIGS / greedy[0].config, greedy[0].overrides)
        assert cfg.planner.type == "greedy" and cfg.planner.k_exec == 1 and cfg.eval.coverage_curve
        assert load_config(ROOT_CONFIGS / graph.config, graph.overrides).planner.type == "graph"
    others = [e for e in exps if e.key == "hybrid@none/none"]
    assert others and all("eval.coverage_curve=true" not in e.overrides for e in others)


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
        ("octomap_0.01m", COMBINED): [_m(0.47, 0.1, total=2.0)],
        ("octomap_plugin_0.01m", COMBINED): [_m(0.47, 0.1, total=9.0)],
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
    detail = {claim: text for claim, _, text in targets(data)}
    assert verdict["SGS with both mixins: F1 >= 0.90"] is True
    assert verdict["... and >= 1.8x the 0.01 m semantic-occupancy baseline"] is True
    assert verdict["sgs: both mixins beat vanilla on F1 and Chamfer"] is True
    assert verdict["ablation order: both > robust mapping > vanilla (F1)"] is True
    assert verdict["pruning alone loses recall"] is True
    assert verdict["pruning removes >= 69% of Gaussians"] is True
    assert verdict["... and >= 40% of splat-mapping time"] is True
    loop_claim = "hybrid loop <= 1.0x the 0.01 m OctoMap loop's time per viewpoint"
    assert verdict[loop_claim] is True  # 2.5 s against OctoMap's 9.0 s
    assert detail[loop_claim] == "2.50 vs 9.00 s/vp (0.28x); semantic_voxels 0.01 m: 2.00 s/vp (1.25x)"
    assert verdict["fruit count accuracy >= 80%"] is True
    assert verdict["fruit volume accuracy >= 80%"] is False
    report = write_bench_report(tmp_path, data).read_text()
    assert "0.930 ± 0.000 (0.946 ± 0.016)" in report  # ours beside the paper's SGS (Ours) F1
    runtime = report[report.index("## Full-loop runtime") : report.index("## Phenotyping")]
    assert [r.split(" |")[0] for r in runtime.splitlines() if r.startswith("| octomap")] == [
        "| octomap_plugin_0.01m",
        "| octomap_0.01m",
    ]
    assert f"| {loop_claim} | met | 2.50 vs 9.00 s/vp (0.28x)" in report
    assert (tmp_path / "figures" / "f1_noise.png").exists()


def test_the_loop_time_target_is_not_met_above_the_octomap_loops_time_and_unmeasured_without_it():
    def claim(results):
        data = {"aggregate": aggregate(results), "backbones": [], "scenes": [], "runs": []}
        return next((ok, text) for c, ok, text in targets(data) if c.startswith("hybrid loop <="))

    hybrid = {("hybrid", COMBINED): [_m(0.9, 0.01, total=3.0)]}
    slower = {("octomap_plugin_0.01m", COMBINED): [_m(0.5, 0.1, total=2.9)]}
    assert claim(hybrid | slower) == (False, "3.00 vs 2.90 s/vp (1.03x); semantic_voxels 0.01 m: -")
    equal = {("octomap_plugin_0.01m", COMBINED): [_m(0.5, 0.1, total=3.0)]}
    assert claim(hybrid | equal)[0] is True
    # only the semantic_voxels loop: reported beside, but it does not decide the target
    voxels = {("octomap_0.01m", COMBINED): [_m(0.5, 0.1, total=9.0)]}
    ok, text = claim(hybrid | voxels)
    assert ok is None and text.endswith("semantic_voxels 0.01 m: 9.00 s/vp (0.33x)")


def test_fixed_protocol_records_once_per_scene_then_replays_every_condition_on_it(tmp_path):
    from octosplat.pipeline.bench import RESIMULATE, experiments_fixed

    exps = experiments_fixed([(2, 1), (5, 3)], ["sgs", "surfel2d"])
    recordings = [e for e in exps if e.record]
    assert [e.scene for e in recordings] == [(2, 1), (5, 3)] and exps[:2] == recordings
    assert all(e.kind == "run" and e.condition == COMBINED for e in recordings)
    replays = [e for e in exps if e.kind == "replay"]
    assert len(replays) == len(exps) - 2
    for e in replays:
        assert all(o in e.overrides for o in RESIMULATE)
        rec = next(r for r in recordings if r.scene == e.scene)
        assert e.bag(tmp_path) == rec.bag(tmp_path)  # every replay maps its scene's one recording
    keys = {e.key for e in replays if e.scene == (2, 1)}
    assert {f"sgs_ours@{c}" for c in CONDITIONS} <= keys
    assert {f"octomap_0.01m@{c}" for c in CONDITIONS} <= keys
    assert {f"sgs{s}@{COMBINED}" for s in ("", "_rm", "_bp", "_ours")} <= keys
    assert {f"surfel2d@{COMBINED}", f"surfel2d_ours@{COMBINED}"} <= keys
    assert "sgs@seg/none" not in keys  # the ablation runs under combined noise only


def test_parse_scenes_accepts_rows_ranges_and_replicas():
    from octosplat.core.errors import ValidationError
    from octosplat.pipeline.bench import parse_scenes

    assert parse_scenes("2-4,5:3,2") == [(2, 1), (3, 1), (4, 1), (5, 3)]
    for bad in ("7", "2:6", "a-b", "1:2:3"):
        with pytest.raises(ValidationError, match="--scene"):
            parse_scenes(bad)


def _run(name, cond, scene, **metrics):
    return {"experiment": name, "condition": cond, "row": scene[0], "replica": scene[1], "metrics": metrics}


def test_paired_results_pair_scenes_and_judge_targets_on_mean_or_interval():
    from octosplat.pipeline.bench_paired import Comparison, paired_results, reproduction

    scenes = [(2, 1), (3, 1), (5, 1)]
    runs = []
    for i, sc in enumerate(scenes):
        runs += [
            _run("sgs_ours", "none/none", sc, f1=0.90 + 0.01 * i),
            _run("sgs_ours", "seg/none", sc, f1=0.88 + 0.01 * i, num_gaussians=30),
            _run("sgs", "seg/none", sc, num_gaussians=100),
            _run("hybrid", COMBINED, sc, f1=0.7, provenance={"section_hashes": {"backbone": "a"}}),
            _run(
                "sgs_ours",
                COMBINED,
                sc,
                f1=0.7005,
                provenance={"section_hashes": {"backbone": "a" if i < 2 else "b"}},
            ),
        ]
    runs.append(_run("sgs_ours", "none/none", (6, 1), f1=0.5))  # unpaired: left out
    comps = (
        Comparison("seg", "f1", "sgs_ours@seg/none", "sgs_ours@none/none", target=(">=", -0.03, "mean")),
        Comparison("strict", "f1", "sgs_ours@seg/none", "sgs_ours@none/none", target=(">", 0.0, "lower")),
        Comparison(
            "pruned", "num_gaussians", "sgs_ours@seg/none", "sgs@seg/none", kind="reduction",
            target=(">=", 0.69, "mean"),
        ),
        Comparison("absent", "f1", "gs3lam@seg/none", "sgs@seg/none"),
    )  # fmt: skip
    out = {r["name"]: r for r in paired_results(runs, comps)}
    assert set(out) == {"seg", "strict", "pruned"}
    seg = out["seg"]
    assert seg["n"] == 3 and seg["mean"] == pytest.approx(-0.02) and seg["met"] is True
    assert seg["ci95"] == pytest.approx([-0.02, -0.02], abs=1e-9)
    assert out["strict"]["met"] is False
    assert out["pruned"]["mean"] == pytest.approx(0.70) and out["pruned"]["met"] is True
    assert set(seg["per_scene"]) == {"row2_rep1", "row3_rep1", "row5_rep1"}
    repro = reproduction(runs)
    assert repro["row2_rep1"] == pytest.approx(0.0005) and repro["row3_rep1"] == pytest.approx(0.0005)
    assert repro["row5_rep1"] is None  # mapped with another backbone config than it was recorded with


def test_active_comparisons_pair_graph_and_greedy_per_scene():
    from octosplat.pipeline.bench_paired import ACTIVE_COMPARISONS, paired_results

    runs = []
    for i, sc in enumerate([(1, 1), (5, 1), (2, 1)]):
        runs += [
            _run("hybrid", COMBINED, sc, f1=0.80 + 0.02 * i, viewpoints_to_coverage=6 + i),
            _run("hybrid_greedy", COMBINED, sc, f1=0.75, viewpoints_to_coverage=9 + 2 * i),
        ]
    runs.append(_run("hybrid_greedy", COMBINED, (6, 1), f1=0.1, viewpoints_to_coverage=None))  # unpaired
    out = paired_results(runs, ACTIVE_COMPARISONS)
    by_metric = {r["metric"]: r for r in out}
    assert set(by_metric) == {"f1", "viewpoints_to_coverage"}
    assert by_metric["f1"]["n"] == 3 and by_metric["f1"]["mean"] == pytest.approx(0.07)
    vtc = by_metric["viewpoints_to_coverage"]
    assert vtc["mean"] == pytest.approx(-4.0) and "lower is better" in vtc["name"]
    assert vtc["per_scene"] == pytest.approx({"row1_rep1": -3.0, "row2_rep1": -5.0, "row5_rep1": -4.0})
    assert all(r["target"] is None and r["met"] is None for r in out)


def test_active_bench_reports_graph_against_greedy_from_finished_folders(tmp_path):
    import json

    from octosplat.pipeline.bench import bench

    root, scenes = tmp_path / "bench", [(1, 1), (5, 1)]
    only = [f"hybrid_greedy@{COMBINED}"]
    for i, sc in enumerate(scenes):  # finished run folders are reused as they are: nothing runs
        for e in experiments([sc], ["sgs"]):
            if e.record or e.key in only:
                graph = e.name == "hybrid"
                m = {"f1": 0.8 + 0.1 * i if graph else 0.7, "viewpoints_to_coverage": 5 if graph else 8 + i}
                e.folder(root).mkdir(parents=True)
                (e.folder(root) / "metrics.json").write_text(json.dumps(m))
    data = bench(root, scenes=scenes, only=only)
    assert not data["failed"] and len(data["runs"]) == 4
    paired = {p["metric"]: p for p in data["paired"]}
    assert paired["f1"]["mean"] == pytest.approx(0.15) and paired["f1"]["n"] == 2
    assert paired["viewpoints_to_coverage"]["mean"] == pytest.approx(-3.5)
    assert "viewpoints_to_coverage" in (root / "report.md").read_text()
