"""A mission over crop rows on a tiny three-row greenhouse: per-row submaps saved and dropped,
the global occupancy map, per-row and total evaluation, resume across rows, bad rows."""

from __future__ import annotations

import csv
import gc
import json
import weakref
from pathlib import Path

import numpy as np
import pytest
from state_compare import assert_same_state

from octosplat.config import load_config
from octosplat.core.errors import ConfigError, ValidationError
from octosplat.io.checkpoint import CheckpointDir, load_checkpoint
from octosplat.pipeline.rows import ROWS_DIR, SUBMAP_PLY, SUBMAP_STATE, row_folder
from octosplat.pipeline.run import run
from octosplat.splat.export import read_gaussian_ply

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
ROWS = [1, 2, 5]
TINY = [
    "camera.width=96",
    "camera.height=72",
    "backbone.iterations=5",
    "mission.waypoints=[0]",
    "mission.viewpoints_per_waypoint=2",
    "eval.novel_views=1",
    "output.report=false",
    "scene.neighbour_rows=false",
]
THREE_ROWS = [*TINY, "eval.coverage_curve=true", f"scene.rows={ROWS}", f"mission.rows={ROWS}"]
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
    "gt_fruit_count",
    "viewpoints",
)


class _Watch:
    """Observer: the backbones alive at each viewpoint, and the occupancy map's identity."""

    def __init__(self) -> None:
        self.seen: weakref.WeakSet = weakref.WeakSet()
        self.alive: list[int] = []
        self.rows: list[int | None] = []
        self.occupancy: set[int] = set()
        self.occupied = np.zeros((0, 3))

    def __call__(self, loop, frame, timing) -> None:
        self.seen.add(loop.c.backbone)
        gc.collect()
        self.alive.append(len(self.seen))
        self.rows.append(loop.current_row)
        self.occupancy.add(id(loop.c.occupancy))
        self.occupied = np.asarray(loop.c.occupancy.occupied_points())


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("rows") / "run"
    watch = _Watch()
    metrics = run(load_config(SMOKE, THREE_ROWS), out, progress=False, observers=[watch])
    return out, metrics, watch


def test_each_row_is_a_submap_saved_to_the_run_folder(reference) -> None:
    out, m, watch = reference
    assert watch.rows == [1, 1, 2, 2, 5, 5]
    assert sorted(p.name for p in (out / ROWS_DIR).iterdir()) == [f"row_{r}" for r in ROWS]
    assert not (out / "gaussians.ply").exists()
    total = 0
    for i, r in enumerate(ROWS):
        folder = row_folder(out, r)
        state = load_checkpoint(folder / SUBMAP_STATE)
        means = read_gaussian_ply(folder / SUBMAP_PLY).means
        assert len(state["keyframes"]) == 2  # its own keyframes: the row's two viewpoints
        assert len(means) == m["rows"][str(r)]["num_gaussians"] > 0
        assert abs(np.median(means[:, 1]) - 2.0 * i) < 0.5  # the row's own Gaussians (y = 2 i)
        total += len(means)
    assert m["num_gaussians"] == total


def test_memory_holds_one_rows_splats_and_one_global_occupancy_map(reference) -> None:
    _, _, watch = reference
    assert max(watch.alive) == 1  # the rows left behind were dropped from memory
    assert len(watch.occupancy) == 1
    ys = watch.occupied[:, 1]
    for i in range(len(ROWS)):
        assert np.any(np.abs(ys - 2.0 * i) < 0.3), f"no occupied voxels at row {ROWS[i]}"


def test_metrics_have_a_section_per_row_and_the_totals(reference) -> None:
    out, m, _ = reference
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(m))
    rows = m["rows"]
    assert list(rows) == [str(r) for r in ROWS]
    assert m["viewpoints"] == sum(rows[k]["viewpoints"] for k in rows) == 6
    assert m["gt_fruit_count"] == sum(rows[k]["gt_fruit_count"] for k in rows)
    assert m["fruit_count"] == sum(rows[k]["fruit_count"] for k in rows)
    assert m["num_fruit_points"] == sum(rows[k]["num_fruit_points"] for k in rows)
    for k in rows:
        assert rows[k]["gt_fruit_count"] > 0 and 0 < rows[k]["f1"] <= 1 and rows[k]["fruit_count"] > 0
        assert rows[k]["seconds_per_viewpoint"]["total"] > 0 and rows[k]["peak_memory_mb"] > 100
    precisions = [rows[k]["precision"] for k in rows]
    assert min(precisions) - 1e-9 <= m["precision"] <= max(precisions) + 1e-9
    timings = list(csv.DictReader((out / "timings.csv").open()))
    assert [int(t["row"]) for t in timings] == [1, 1, 2, 2, 5, 5]
    # the coverage of the row being mapped: it starts again in every row
    cover = m["coverage_curve"]
    assert len(cover) == 6 and all(0 <= c <= 1 for c in cover)
    assert cover[1] >= cover[0] and cover[3] >= cover[2] and cover[5] >= cover[4]
    assert cover[1] == pytest.approx(rows["1"]["recall"], abs=1e-6)


def test_fruits_csv_carries_the_row(reference) -> None:
    out, m, _ = reference
    with (out / "fruits.csv").open() as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames[:2] == ["row", "id"]
        table = list(reader)
    assert len(table) == m["fruit_count"]
    for r in ROWS:
        assert sum(int(t["row"]) == r for t in table) == m["rows"][str(r)]["fruit_count"]


def test_a_run_stopped_in_row_three_resumes_there_and_ends_as_an_uninterrupted_one(reference, tmp_path):
    ref_out, ref, _ = reference
    out = tmp_path / "stopped"
    config = load_config(SMOKE, THREE_ROWS)
    assert run(config, out, progress=False, stop_after=2) == {}  # at the end of row 1, not yet left
    assert not (out / ROWS_DIR).exists()
    assert run(None, out, resume=True, progress=False, stop_after=3) == {}  # in row 3 (row 5)
    assert sorted(p.name for p in (out / ROWS_DIR).iterdir()) == ["row_1", "row_2"]
    state, step = CheckpointDir(out / "checkpoints").load_latest()
    assert step == 5 and state["loop"]["waypoint_cursor"] == 2
    m = run(None, out, resume=True, progress=False)
    for k in COMPARED:
        assert m[k] == pytest.approx(ref[k], rel=1e-6), k
    for r in ROWS:
        for k in COMPARED:
            assert m["rows"][str(r)][k] == pytest.approx(ref["rows"][str(r)][k], rel=1e-6), (r, k)
        a = load_checkpoint(row_folder(out, r) / SUBMAP_STATE)
        b = load_checkpoint(row_folder(ref_out, r) / SUBMAP_STATE)
        assert_same_state(a["store"], b["store"], f"row {r} store")
    assert (out / "fruits.csv").read_text() == (ref_out / "fruits.csv").read_text()


def test_a_mission_over_one_row_maps_what_the_plain_mission_maps(tmp_path) -> None:
    one = [*TINY, "eval.novel_views=2"]
    plain = run(load_config(SMOKE, one), tmp_path / "plain", progress=False)
    rows = run(load_config(SMOKE, [*one, "mission.rows=[1]"]), tmp_path / "rows", progress=False)
    for k in COMPARED:
        assert rows[k] == pytest.approx(plain[k], rel=1e-6), k
        assert rows["rows"]["1"][k] == pytest.approx(plain[k], rel=1e-6), k
    a = read_gaussian_ply(tmp_path / "plain" / "gaussians.ply").means
    b = read_gaussian_ply(row_folder(tmp_path / "rows", 1) / SUBMAP_PLY).means
    np.testing.assert_array_equal(a, b)


def test_bad_mission_rows_are_rejected_naming_the_field_and_value(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"mission\.rows: row 2 is listed more than once"):
        load_config(SMOKE, [*THREE_ROWS[:-1], "mission.rows=[2,1,2]"])
    with pytest.raises(ConfigError, match=r"mission\.rows: at least one row"):
        load_config(SMOKE, [*TINY, "mission.rows=[]"])
    cases = (
        ([*THREE_ROWS[:-1], "mission.rows=[1,3]"], r"got \[3\], expected rows of the scene, \[1, 2, 5\]"),
        ([*TINY, "mission.rows=[2]"], r"got \[2\], expected rows of the scene, \[1\]"),
        ([*TINY, "mission.rows=[1]", "backbone=null"], r"got \[1\], expected null without a splat backbone"),
    )
    for i, (sets, expected) in enumerate(cases):
        with pytest.raises(ValidationError, match=r"mission\.rows: " + expected):
            run(load_config(SMOKE, sets), tmp_path / f"bad{i}", progress=False)
