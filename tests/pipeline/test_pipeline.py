"""The whole loop on the tiny smoke pipeline: outputs, kill-and-resume, record-and-replay."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from octosplat.config import load_config
from octosplat.pipeline.replay import replay
from octosplat.pipeline.run import run

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
OUTPUTS = (
    "config.yaml",
    "metrics.json",
    "timings.csv",
    "gaussians.ply",
    "fruit_points.ply",
    "fruits.csv",
    "report.md",
)
COMPARED = (
    "chamfer_m",
    "precision",
    "recall",
    "f1",
    "psnr",
    "ssim",
    "depth_l1_m",
    "miou",
    "count_accuracy",
    "volume_accuracy",
    "num_gaussians",
    "fruit_count",
    "viewpoints",
)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    bag = out.parent / "obs.bag"
    metrics = run(load_config(SMOKE), out, progress=False, record=str(bag))
    return out, bag, metrics


def test_metrics_state_their_provenance(reference_run):
    out, _, _ = reference_run
    prov = json.loads((out / "metrics.json").read_text())["provenance"]
    assert len(prov["config_hash"]) == 16 and prov["cpu_count"] >= 1 and prov["threads"] >= 1
    assert prov["commit"] is None or len(prov["commit"]) == 40
    assert prov["dirty"] in (True, False, None) and prov["python"].count(".") == 2


def test_smoke_run_writes_every_output_with_sane_values(reference_run):
    out, bag, m = reference_run
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(m))
    assert m["viewpoints"] == 4
    assert 0 <= m["precision"] <= 1 and 0 <= m["recall"] <= 1 and 0 <= m["f1"] <= 1
    assert 0 < m["chamfer_m"] < 1.0
    assert m["num_gaussians"] > 1000
    assert 5 < m["psnr"] < 60 and 0 <= m["miou"] <= 1
    assert m["peak_memory_mb"] > 100
    spv = m["seconds_per_viewpoint"]
    assert {"occupancy_mapping", "splat_mapping", "planning", "execution", "total"} <= set(spv)
    assert all(v >= 0 for v in spv.values()) and spv["total"] > 0
    rows = (out / "timings.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and rows[0].startswith("viewpoint,waypoint")
    from octosplat.splat.export import read_gaussian_ply

    assert len(read_gaussian_ply(out / "gaussians.ply").means) == m["num_gaussians"]
    for fig in ("views.png", "map_top.png", "runtime.png"):
        assert (out / "figures" / fig).exists()
    assert "figures/views.png" in (out / "report.md").read_text()


def _cli_run(out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "octosplat.cli", "run", str(SMOKE), "--out", str(out), "--no-progress"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )


def test_kill_and_resume_equals_an_uninterrupted_run(reference_run, tmp_path):
    _, _, ref = reference_run
    out = tmp_path / "killed"
    proc = _cli_run(out)
    latest = out / "checkpoints" / "latest.json"
    deadline = time.time() + 120
    while not latest.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "metrics.json").exists()
    leftovers = [p.name for p in out.rglob("*") if ".tmp" in p.name]
    resumed = subprocess.run(
        [sys.executable, "-m", "octosplat.cli", "run", "--resume", str(out), "--no-progress"],
        capture_output=True,
        text=True,
    )
    assert resumed.returncode == 0, resumed.stderr
    m = json.loads((out / "metrics.json").read_text())
    for k in COMPARED:
        assert m[k] == pytest.approx(ref[k], rel=1e-6), k
    del leftovers


def test_record_then_replay_gives_the_same_map(reference_run, tmp_path):
    out, bag, ref = reference_run
    m = replay(bag, load_config(SMOKE), tmp_path / "replayed")
    for k in COMPARED:
        assert m[k] == pytest.approx(ref[k], rel=1e-6), k
    from octosplat.splat.export import read_gaussian_ply

    a = read_gaussian_ply(out / "gaussians.ply").means
    b = read_gaussian_ply(tmp_path / "replayed" / "gaussians.ply").means
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_replay_with_the_noise_drawn_again_reproduces_the_live_run(reference_run, tmp_path):
    # The recording carries the simulator's ground truth; colour, depth and labels are drawn
    # again at replay time, exactly as the live simulator drew them.
    out, bag, ref = reference_run
    sets = ["bag.sensor_noise=resimulate", "bag.topics.labels=null", "bag.topics.confidence=null"]
    m = replay(bag, load_config(SMOKE, sets), tmp_path / "resimulated")
    for k in COMPARED:
        assert m[k] == pytest.approx(ref[k], rel=1e-6), k


def test_replay_under_another_noise_condition_maps_other_frames(reference_run, tmp_path):
    _, bag, ref = reference_run
    sets = [
        "bag.sensor_noise=resimulate",
        "bag.topics.labels=null",
        "bag.topics.confidence=null",
        "segmenter.type=oracle",
        "scene.depth_noise.enabled=false",
    ]
    seen: dict = {}
    m = replay(bag, load_config(SMOKE, sets), tmp_path / "clean", on_mapped=lambda c: seen.update(c=c))
    assert m["viewpoints"] == ref["viewpoints"]
    assert m["num_gaussians"] != ref["num_gaussians"]
    # oracle labels and exact depth: every keyframe holds the true classes and depth
    kf = seen["c"].backbone.keyframes[0]
    assert float(kf.confidence.min()) == 1.0


def test_a_run_folder_is_never_overwritten(reference_run):
    out, _, _ = reference_run
    r = subprocess.run(
        [sys.executable, "-m", "octosplat.cli", "run", str(SMOKE), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--resume" in r.stderr and "Traceback" not in r.stderr


def test_bad_frames_are_skipped_and_counted(tmp_path, monkeypatch):
    from octosplat.core.errors import FrameError
    from octosplat.sim.executor import SimExecutor

    real = SimExecutor.execute
    calls = {"n": 0}

    def flaky(self, vp):
        calls["n"] += 1
        if calls["n"] == 2:
            raise FrameError("frame.depth", "shape (1, 1)", "[120, 160]")
        if calls["n"] == 3:
            return None
        return real(self, vp)

    monkeypatch.setattr(SimExecutor, "execute", flaky)
    m = run(load_config(SMOKE, ["eval.novel_views=0"]), tmp_path / "flaky", progress=False)
    assert m["rejected_frames"] == 1 and m["failed_motions"] == 1
    assert m["viewpoints"] == 4
