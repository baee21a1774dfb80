"""The bench's executors on a tiny fixed-protocol bench: serial, two local workers and Ray agree.

The bench here is two scenes of the smoke mission (one waypoint, 4 viewpoints, 160x120), each a
recording and its replays, run as real subprocesses; Ray is a local instance with 2 CPUs.
"""

import json
import logging
import os
import shutil
import sys
from pathlib import Path

import pytest

import octosplat.pipeline.bench as bench_mod
from octosplat.core.errors import OctoSplatError, ValidationError
from octosplat.pipeline.bench import COMBINED, RESIMULATE, ROOT_CONFIGS, Experiment, bench, experiments_fixed
from octosplat.pipeline.bench_exec import check_executor, run_plan

pytestmark = pytest.mark.slow

SCENES = [(1, 1), (5, 1)]
NOT_COMPARED = {
    "provenance",
    "seconds_per_viewpoint",
    "wall_seconds",
    "peak_memory_mb",
    "cuda_peak_memory_mb",
}


def _tiny_plan(scenes, backbones):
    """Per scene the recording and SGS with both mixins under combined noise; the 0.01 m
    occupancy baseline without noise on the first scene."""
    keep = {("hybrid", COMBINED), ("sgs_ours", COMBINED)}
    return [
        e
        for e in experiments_fixed(scenes, backbones)
        if (e.name, e.condition) in keep or (e.key == "octomap_0.01m@none/none" and e.scene == scenes[0])
    ]


def _configs(folder: Path) -> Path:
    """bench.yaml on the smoke mission, with the occupancy overlays the bench's own configs add."""
    folder.mkdir()
    smoke = os.path.relpath(ROOT_CONFIGS / "smoke.yaml", folder)  # relative: sent to Ray workers
    (folder / "bench.yaml").write_text(f"extends: {smoke}\n")
    for res in ("0.01", "0.015"):
        (folder / f"bench_octomap_{res}.yaml").write_text(
            f"extends: bench.yaml\n\noccupancy:\n  resolution: {res}\n\nbackbone: null\n"
        )
    (folder / "bench_broken.yaml").write_text("extends: bench.yaml\n\ncamera:\n  width: -5\n")
    return folder


def _comparable(data):
    """bench.json without timing, memory and provenance (keys and the paired timing rows)."""

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in NOT_COMPARED}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    out = strip(data)
    out["paired"] = [p for p in out["paired"] if not p["metric"].startswith("seconds_per_viewpoint")]
    return out


@pytest.fixture(scope="module")
def configs(tmp_path_factory):
    return _configs(tmp_path_factory.mktemp("bench_exec") / "configs")


@pytest.fixture(scope="module")
def serial(configs, tmp_path_factory):
    """The tiny bench run serially: (bench folder, bench.json)."""
    root = tmp_path_factory.mktemp("serial") / "bench"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(bench_mod, "experiments_fixed", _tiny_plan)
        data = bench(root, scenes=SCENES, configs=configs, protocol="fixed")
    return root, data


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setattr(bench_mod, "experiments_fixed", _tiny_plan)


def _run_folders(root: Path) -> dict[str, set[str]]:
    return {
        m.parent.relative_to(root).as_posix(): {
            p.relative_to(m.parent).as_posix() for p in m.parent.rglob("*")
        }
        for m in root.rglob("metrics.json")
    }


def test_serial_bench_runs_every_experiment_of_the_plan(serial):
    root, data = serial
    assert data["failed"] == []
    keys = [(r["experiment"], r["condition"], r["row"], r["replica"]) for r in data["runs"]]
    assert keys == [
        ("hybrid", COMBINED, 1, 1),
        ("hybrid", COMBINED, 5, 1),
        ("octomap_0.01m", "none/none", 1, 1),
        ("sgs_ours", COMBINED, 1, 1),
        ("sgs_ours", COMBINED, 5, 1),
    ]  # the plan's order
    assert set(data["reproduction_f1"]) == {"row1_rep1", "row5_rep1"}
    assert (root / "row1_rep1" / "recording.bag").is_dir() and (root / "row5_rep1" / "recording.bag").is_dir()


def test_ray_bench_matches_serial_and_brings_every_file_back(serial, configs, ray_cluster, tiny, tmp_path):
    root, data = serial
    out = bench(tmp_path / "bench", scenes=SCENES, configs=configs, protocol="fixed", executor="ray")
    assert _comparable(out) == _comparable(data)
    assert json.loads((tmp_path / "bench" / "bench.json").read_text())["runs"] == out["runs"]
    assert _run_folders(tmp_path / "bench") == _run_folders(root)  # run folders written by the driver
    for scene in ("row1_rep1", "row5_rep1"):
        bag = tmp_path / "bench" / scene / "recording.bag"
        assert sorted(p.name for p in bag.iterdir()) == sorted(
            p.name for p in (root / scene / "recording.bag").iterdir()
        )


def test_two_workers_match_serial(serial, configs, tiny, tmp_path):
    _, data = serial
    out = bench(tmp_path / "bench", scenes=SCENES, configs=configs, protocol="fixed", workers=2)
    assert _comparable(out) == _comparable(data)


def test_ray_resumes_an_interrupted_bench(serial, configs, ray_cluster, tiny, tmp_path):
    root, data = serial
    shutil.copytree(root, tmp_path / "bench")
    reused = tmp_path / "bench" / "row1_rep1" / "seg-depth" / "sgs_ours" / "metrics.json"
    marked = json.loads(reused.read_text()) | {"f1": 0.123456}
    reused.write_text(json.dumps(marked))  # a finished run: must be taken as it is
    rerun = tmp_path / "bench" / "row5_rep1" / "seg-depth" / "sgs_ours"
    (rerun / "metrics.json").unlink()  # interrupted: its folder is there, its metrics are not
    out = bench(tmp_path / "bench", scenes=SCENES, configs=configs, protocol="fixed", executor="ray")
    runs = {(r["experiment"], r["row"]): r["metrics"] for r in out["runs"]}
    assert runs[("sgs_ours", 1)]["f1"] == 0.123456
    serial_runs = {(r["experiment"], r["row"]): r["metrics"] for r in data["runs"]}
    assert runs[("sgs_ours", 5)]["f1"] == serial_runs[("sgs_ours", 5)]["f1"]  # replayed again
    assert (rerun / "metrics.json").exists() and out["failed"] == []


def _broken_scene(scenes, backbones):
    """The tiny plan and a third scene whose recording's config is invalid, with its replay."""
    sc = (6, 1)
    sets = [f"scene.row={sc[0]}", f"scene.replica={sc[1]}"]
    rec = Experiment(
        "hybrid", COMBINED, sc, config="bench_broken.yaml", overrides=sets, record=True, protocol="fixed"
    )
    replay = Experiment(
        "sgs_ours", COMBINED, sc, kind="replay", overrides=sets + RESIMULATE, protocol="fixed"
    )
    return [rec] + _tiny_plan(scenes, backbones) + [replay]


@pytest.mark.parametrize("executor", ["serial", "ray"])
def test_a_failing_experiment_is_retried_once_then_reported(
    serial, configs, ray_cluster, executor, monkeypatch, tmp_path, caplog
):
    root, data = serial
    shutil.copytree(root, tmp_path / "bench")  # the working experiments are finished already
    monkeypatch.setattr(bench_mod, "experiments_fixed", _broken_scene)
    with caplog.at_level(logging.WARNING, logger="octosplat.pipeline.bench_exec"):
        out = bench(tmp_path / "bench", scenes=SCENES, configs=configs, protocol="fixed", executor=executor)
    assert out["runs"] == data["runs"]  # the others finish
    rec, replay = out["failed"]
    assert {k: rec[k] for k in ("experiment", "condition", "row", "replica")} == {
        "experiment": "hybrid",
        "condition": COMBINED,
        "row": 6,
        "replica": 1,
    }
    assert "camera.width" in rec["error"]
    assert replay["experiment"] == "sgs_ours" and replay["row"] == 6
    assert "recording" in replay["error"] and "failed" in replay["error"]
    retries = [r for r in caplog.records if "retrying" in r.getMessage()]
    assert len(retries) == 1 and "hybrid seg/depth row 6" in retries[0].getMessage()
    assert json.loads((tmp_path / "bench" / "bench.json").read_text())["failed"] == out["failed"]


def test_executor_settings_are_checked():
    for args, field in (
        (("dask", 1, None), "--executor"),
        (("serial", 0, None), "--workers"),
        (("ray", 2, None), "--workers"),
        (("serial", 1, "auto"), "--address"),
    ):
        with pytest.raises(ValidationError, match=field):
            check_executor(*args)
    check_executor("ray", 1, "auto")


def test_ray_missing_is_named_with_the_option(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(OctoSplatError, match="--executor ray"):
        run_plan([], tmp_path, tmp_path, executor="ray")
