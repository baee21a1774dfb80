"""The bench report's optional sections (provenance, paired differences) and its figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from octosplat.eval.paired import paired_difference
from octosplat.pipeline.bench import aggregate
from octosplat.pipeline.bench_report import write_bench_report


def _data(**extra) -> dict:
    results = {
        ("hybrid", "seg/depth"): [{"f1": 0.92}, {"f1": 0.90}],
        ("octomap_0.01m", "seg/depth"): [{"f1": 0.45}, {"f1": 0.49}],
        ("hybrid", "none/none"): [{"f1": 0.95}],
    }
    return {
        "aggregate": aggregate(results),
        "backbones": [],
        "scenes": [{"row": 2, "replica": 1}, {"row": 3, "replica": 1}],
        "runs": [],
        **extra,
    }


def _paired() -> list[dict]:
    a = {"row2_rep1": 0.90, "row3_rep1": 0.92, "row4_rep1": 0.91}
    b = {"row2_rep1": 0.91, "row3_rep1": 0.95, "row4_rep1": 0.93}
    d = paired_difference(a, b)
    return [
        {"name": "seg/none - none/none", "metric": "f1", "a": "sgs_ours@seg/none", "b": "sgs_ours@none/none",
         **d, "target": {"op": ">=", "value": -0.03, "on": "lower"}, "met": True},
        {"name": "hybrid - octomap_0.01m", "metric": "seconds_per_viewpoint", "a": "hybrid@seg/depth",
         "b": "octomap_0.01m@seg/depth", "n": 1, "mean": -6.5, "ci95": None, "method": "t",
         "per_scene": {"row2_rep1": -6.5}, "target": None, "met": None},
    ]  # fmt: skip


def test_report_renders_provenance_and_paired_differences(tmp_path: Path) -> None:
    prov = {
        "commit": "abc123",
        "dirty": False,
        "cpu": "AMD EPYC 7B13 | 2 cores",
        "threads": 2,
        "torch": "2.13.0",
    }
    text = write_bench_report(tmp_path, _data(provenance=prov, paired=_paired())).read_text()
    lines = text.splitlines()
    # provenance first, as a key/value table, before the scene list
    assert lines.index("## Provenance") < next(i for i, s in enumerate(lines) if s.startswith("Scenes:"))
    for row in (
        "| commit | abc123 |",
        "| dirty | no |",
        "| threads | 2 |",
        "| cpu | AMD EPYC 7B13 \\| 2 cores |",
    ):
        assert row in lines, row
    half = 4.302652729911275 * np.std([-0.01, -0.03, -0.02], ddof=1) / np.sqrt(3)
    lo, hi = -0.02 - half, -0.02 + half
    assert "| name | metric | n | mean | 95% interval | method | target | met |" in lines
    interval = f"[{lo:.3g}, {hi:.3g}]"
    row = f"| seg/none - none/none | f1 | 3 | -0.02 | {interval} | t | \u2265 -0.03 (lower bound) | met |"
    assert row in lines
    assert "| hybrid - octomap_0.01m | seconds_per_viewpoint | 1 | -6.5 | - | t | - | - |" in lines
    assert "![paired differences](figures/paired.png)" in lines
    assert lines.index("## Paired differences") < lines.index("## Targets")
    im = Image.open(tmp_path / "figures" / "paired.png")
    assert im.format == "PNG" and im.width > 500 and im.height > 250
    assert (tmp_path / "figures" / "f1_noise.png").exists()


def test_report_without_the_optional_sections_leaves_them_out(tmp_path: Path) -> None:
    for extra in ({}, {"paired": [], "provenance": {}}):
        text = write_bench_report(tmp_path, _data(**extra)).read_text()
        assert "Provenance" not in text and "Paired differences" not in text and "paired.png" not in text
        assert text.startswith("# OctoSplat bench\n") and "## Targets" in text
    assert not (tmp_path / "figures" / "paired.png").exists()


def test_f1_figure_has_a_bar_per_series_and_condition(tmp_path: Path) -> None:
    from octosplat.pipeline.bench_report import f1_figure

    path = f1_figure(_data(), tmp_path / "figs" / "f1.png")
    im = np.asarray(Image.open(path).convert("RGB"))
    red = np.all(im == (0xD8, 0x3A, 0x3A), axis=-1)
    grey = np.all(im == (0x7A, 0x7A, 0x7A), axis=-1)
    # hybrid has two conditions (two red bars), the baseline one (one grey bar), plus legend swatches
    cols_red = np.flatnonzero(red.sum(axis=0) > 20)
    cols_grey = np.flatnonzero(grey.sum(axis=0) > 20)
    assert len(np.split(cols_red, np.flatnonzero(np.diff(cols_red) > 1) + 1)) == 2
    assert len(np.split(cols_grey, np.flatnonzero(np.diff(cols_grey) > 1) + 1)) == 1
    assert red.sum() > grey.sum()
