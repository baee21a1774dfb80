"""Run report: markdown tables and PNG figures from plain data (figure contents: test_eval_figures)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from octosplat.core.interfaces import RenderOutput
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth
from octosplat.eval.figures import ViewPanel, view_grid
from octosplat.eval.phenotyping import FRUITS_CSV_FIELDS, phenotype, write_fruits_csv
from octosplat.eval.report import format_value, metrics_table, view_panel, write_report
from octosplat.eval.views import view_metrics


def _panel(i: int = 0) -> ViewPanel:
    H, W = 30, 40
    gt = np.zeros((H, W, 3), np.uint8)
    gt[..., 1] = 150
    labels = np.full((H, W), 2)
    labels[10:20, 15:25] = 1
    depth = np.full((H, W), 0.6, np.float32)
    return ViewPanel(
        f"view {i}", gt / 255.0, gt, np.eye(3)[labels], labels, depth, depth, caption="PSNR 20 dB"
    )


def test_full_report_writes_markdown_and_figures(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, size=(500, 3))
    labels = rng.integers(0, 3, 500)
    path = np.array([[0.0, -0.5, 0.5], [0.5, -0.5, 0.5], [1.0, -0.5, 0.5]])
    report = write_report(
        tmp_path,
        title="row 1",
        summary={"backbone": "sgs", "viewpoints": 3},
        metrics={"reconstruction": {"chamfer_m": 0.0134, "f1": None}, "phenotyping": {"count_accuracy": 0.8}},
        reference={"reconstruction": {"chamfer_m": (0.013, 0.002)}},
        reference_label="paper",
        views=[_panel(0), _panel(1)],
        map_points=pts,
        map_labels=labels,
        camera_path=path,
        runtime={"occupancy mapping": 0.2, "splat mapping": 2.4},
        fruits=[
            {
                "id": 0,
                "centroid_x": 0.1,
                "centroid_y": 0.2,
                "centroid_z": 0.3,
                "volume": 1.5e-4,
                "num_points": 9,
            }
        ],
        notes=["1 frame skipped: unmatched depth"],
    )
    text = report.read_text()
    assert report == tmp_path / "report.md"
    for needle in (
        "# row 1",
        "| chamfer_m | 0.0134 | 0.013 \u00b1 0.002 |",
        "| f1 | \u2013 | \u2013 |",
        "| paper |",
        "![novel views](figures/views.png)",
        "![map top view](figures/map_top.png)",
        "![runtime](figures/runtime.png)",
        "| 0 | 0.100 | 0.200 | 0.300 | 150 | 9 |",  # volume shown in cm^3
        "| **total** | 2.6 | 100% |",
        "- 1 frame skipped: unmatched depth",
    ):
        assert needle in text, needle
    for name in ("views.png", "map_top.png", "runtime.png"):
        im = Image.open(tmp_path / "figures" / name)
        assert im.format == "PNG" and im.width > 300 and im.height > 100
    assert not list(tmp_path.rglob(".*.tmp"))


def test_report_with_nothing_but_a_title(tmp_path: Path) -> None:
    text = write_report(tmp_path / "r", title="empty run", map_points=np.zeros((0, 3))).read_text()
    assert text.startswith("# empty run") and "##" not in text
    assert list((tmp_path / "r" / "figures").iterdir()) == []


def test_overlapping_phases_use_the_given_total(tmp_path: Path) -> None:
    phases = {"occupancy_mapping": 0.5, "splat_mapping": 2.0, "mapping": 2.0, "planning": 1.0}
    text = write_report(tmp_path, runtime=phases, runtime_total=3.0).read_text()
    assert "| splat_mapping | 2 | 66.7% |" in text and "| **total** | 3 | 100% |" in text


def test_formatting() -> None:
    assert format_value(None) == format_value(float("nan")) == "\u2013"
    assert format_value(float("inf")) == "\u221e" and format_value(0.012345) == "0.01235"
    assert format_value((1.0, 0.5)) == "1 \u00b1 0.5" and format_value(True) == "yes"
    assert metrics_table({"a": 1}).splitlines()[2] == "| a | 1 |"


def test_view_panel_from_render_and_fruits_csv(tmp_path: Path) -> None:
    H, W = 20, 24
    labels = np.ones((H, W), np.int64)
    depth = np.full((H, W), 0.5, np.float32)
    gt = GroundTruth(labels, np.zeros((H, W), np.int64), depth)
    frame = Frame(
        np.full((H, W, 3), 90, np.uint8),
        depth,
        CameraIntrinsics.from_fov(W, H, 60),
        np.eye(4),
        ground_truth=gt,
    )
    render = RenderOutput(np.full((H, W, 3), 90 / 255.0), depth, np.eye(3)[labels], np.ones((H, W)))
    m = view_metrics(render, frame)
    panel = view_panel("v", render, frame, m)
    assert "PSNR 100 dB" in panel.caption and "mIoU 1" in panel.caption
    assert view_grid([panel]).width > 0
    v = np.random.default_rng(1).normal(size=(400, 3))
    res = phenotype(0.03 * v / np.linalg.norm(v, axis=1, keepdims=True))
    p = write_fruits_csv(tmp_path / "fruits.csv", res)
    with p.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == FRUITS_CSV_FIELDS and len(rows) == 1
    assert float(rows[0]["volume"]) == pytest.approx(res.fruits[0].volume)
