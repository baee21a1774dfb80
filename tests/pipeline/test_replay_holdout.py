"""Replay with held-out frames: every N-th recorded frame is scored, never mapped."""

import json
import math
from pathlib import Path

import pytest

from octosplat.cli import main
from octosplat.config import load_config
from octosplat.core.errors import ValidationError
from octosplat.io.bag import read_bag
from octosplat.pipeline.holdout import is_held_out
from octosplat.pipeline.replay import replay
from octosplat.pipeline.run import run

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"


@pytest.fixture(scope="module")
def smoke_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("holdout") / "run"
    bag = out.parent / "obs.bag"
    run(load_config(SMOKE), out, progress=False, record=str(bag))
    return bag


def test_every_nth_frame_is_held_out_and_the_first_is_mapped():
    assert [i for i in range(7) if is_held_out(i, 3)] == [2, 5]
    assert not any(is_held_out(i, None) for i in range(5))
    with pytest.raises(ValidationError, match="bag.holdout_every"):
        is_held_out(0, 1)
    with pytest.raises(Exception, match="holdout_every"):
        load_config(SMOKE, ["bag.holdout_every=1"])


def _check_holdout(m: dict) -> dict:
    h = m["holdout"]
    assert m["holdout_frames"] == 2 and h["frames"] == 2 and h["scored_frames"] == 2
    assert m["viewpoints"] == 2
    assert h["counts"]["miou"] == 2 and 0 <= h["miou"] <= 1
    assert h["counts"]["psnr"] >= 1 and 5 < h["psnr"] < 100
    assert -1 <= h["ssim"] <= 1
    assert math.isfinite(h["depth_l1_m"]) and 0 <= h["depth_l1_m"] < 1.0
    return h


def test_held_out_frames_are_scored_and_never_mapped(smoke_bag, tmp_path):
    frames = list(read_bag(smoke_bag))
    assert len(frames) == 4
    held_ids = {frames[1].frame_id, frames[3].frame_id}
    seen = {}
    m = replay(
        smoke_bag,
        load_config(SMOKE, ["bag.holdout_every=2"]),
        tmp_path / "held",
        on_mapped=lambda c: seen.update(c=c),
    )
    _check_holdout(m)
    keyframes = seen["c"].backbone.keyframes
    assert len(keyframes) == m["viewpoints"] == 2
    assert not held_ids & {k.frame_id for k in keyframes}
    assert json.loads((tmp_path / "held" / "metrics.json").read_text())["holdout"] == json.loads(
        json.dumps(m["holdout"])
    )


def test_cli_flag_sets_holdout(smoke_bag, tmp_path):
    out = tmp_path / "cli"
    argv = ["replay", str(smoke_bag), "--config", str(SMOKE), "--out", str(out), "--holdout-every", "2"]
    assert main(argv) == 0
    m = json.loads((out / "metrics.json").read_text())
    _check_holdout(m)
    assert load_config(out / "config.yaml").bag.holdout_every == 2
