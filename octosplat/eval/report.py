"""The run report: ``report.md`` with metric tables and PNG figures, from plain data.

The pipeline passes in what it has (metric dicts, rendered views as arrays, map points, camera
path, timings, fruit rows); every part is optional and missing parts are left out of the report.
Files are written atomically; this module computes no metric itself.

Layout of ``<out_dir>``::

    report.md
    figures/views.png      novel views beside the reference (RGB, classes, depth)
    figures/map_top.png    top view of the map points by class, with the camera path
    figures/runtime.png    runtime per phase
"""

from __future__ import annotations

import datetime as _dt
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from octosplat.eval.figures import ViewPanel, runtime_chart, top_view, view_grid
from octosplat.io.atomic import write_bytes, write_text

__all__ = ["format_value", "metrics_table", "save_png", "view_panel", "write_report"]

Reference = float | tuple[float, float] | Sequence[float] | None


def save_png(image: Image.Image, path: str | Path) -> Path:
    """Write ``image`` as a PNG atomically; returns the path."""
    buf = io.BytesIO()
    image.save(buf, format="PNG", optimize=True)
    return write_bytes(path, buf.getvalue())


def format_value(v: Any) -> str:
    """A table cell: None/NaN as an en dash, floats with 4 significant digits."""
    if v is None:
        return "\u2013"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "\u2013"
        if math.isinf(v):
            return "\u221e" if v > 0 else "-\u221e"
        return f"{v:.4g}"
    if isinstance(v, (tuple, list)) and len(v) == 2:
        return f"{format_value(v[0])} \u00b1 {format_value(v[1])}"
    return str(v)


def metrics_table(values: Mapping[str, Any], reference: Mapping[str, Reference] | None = None) -> str:
    """A markdown table of ``values`` (metric -> value), with a reference column when given."""
    if reference:
        lines = ["| metric | this run | reference |", "|---|---:|---:|"]
        for k, v in values.items():
            lines.append(f"| {k} | {format_value(v)} | {format_value(reference.get(k))} |")
    else:
        lines = ["| metric | value |", "|---|---:|"]
        lines += [f"| {k} | {format_value(v)} |" for k, v in values.items()]
    return "\n".join(lines)


def _runtime_table(runtime: Mapping[str, float], unit: str, total: float | None) -> str:
    if total is None:
        total = sum(float(v) for v in runtime.values() if v is not None and math.isfinite(v))
    lines = [f"| phase | time [{unit}] | share |", "|---|---:|---:|"]
    for k, v in runtime.items():
        share = (
            f"{100 * float(v) / total:.1f}%" if total > 0 and v is not None and math.isfinite(v) else "\u2013"
        )
        lines.append(f"| {k} | {format_value(v)} | {share} |")
    lines.append(f"| **total** | {format_value(total)} | 100% |")
    return "\n".join(lines)


def _fruit_table(rows: Sequence[Mapping[str, Any]], limit: int) -> str:
    cols = ["id", "centroid_x", "centroid_y", "centroid_z", "volume", "num_points"]
    head = "| id | x [m] | y [m] | z [m] | volume [cm\u00b3] | points |"
    lines = [head, "|---:|---:|---:|---:|---:|---:|"]
    for r in list(rows)[:limit]:
        vals = [r.get(c) for c in cols]
        vol = None if vals[4] is None else float(vals[4]) * 1e6
        cells = (
            [format_value(vals[0])]
            + [f"{float(v):.3f}" for v in vals[1:4]]
            + [format_value(vol), format_value(vals[5])]
        )
        lines.append("| " + " | ".join(cells) + " |")
    if len(rows) > limit:
        lines.append(f"\n{len(rows) - limit} more fruits in fruits.csv.")
    return "\n".join(lines)


def view_panel(name: str, render: Any, reference: Any, metrics: Any | None = None) -> ViewPanel:
    """A :class:`ViewPanel` from a ``RenderOutput``, the reference ``Frame`` and optional
    :class:`~octosplat.eval.views.ViewMetrics` (shown as the row caption).

    Reference labels and depth are the frame's ground truth when it has one, else its own.
    """
    gt = reference.ground_truth
    labels = gt.labels if gt is not None else reference.labels
    depth = gt.depth if gt is not None else reference.depth
    caption = ""
    if metrics is not None:
        parts = [
            ("PSNR", metrics.psnr, " dB"),
            ("SSIM", metrics.ssim, ""),
            ("depth L1", metrics.depth_l1, " m"),
            ("mIoU", metrics.miou, ""),
        ]
        caption = "\n".join(f"{k} {format_value(v)}{u if v is not None else ''}" for k, v, u in parts)
    return ViewPanel(name, render.rgb, reference.rgb, render.semantics, labels, render.depth, depth, caption)


def write_report(
    out_dir: str | Path,
    *,
    title: str = "OctoSplat run",
    summary: Mapping[str, Any] | None = None,
    metrics: Mapping[str, Mapping[str, Any]] | None = None,
    reference: Mapping[str, Mapping[str, Reference]] | None = None,
    reference_label: str = "reference",
    views: Sequence[ViewPanel | Mapping] | None = None,
    map_points: np.ndarray | None = None,
    map_labels: np.ndarray | None = None,
    camera_path: np.ndarray | None = None,
    runtime: Mapping[str, float] | None = None,
    runtime_unit: str = "s",
    runtime_total: float | None = None,
    fruits: Sequence[Mapping[str, Any]] | None = None,
    notes: Sequence[str] | None = None,
    max_fruit_rows: int = 30,
) -> Path:
    """Write ``<out_dir>/report.md`` and its figures; returns the report path.

    Args:
        out_dir: the run folder (created if missing).
        title: report heading.
        summary: key facts shown first (backbone, scene, number of viewpoints, ...).
        metrics: section -> metric -> value, e.g. ``{"reconstruction": {"chamfer_m": 0.013}}``.
        reference: the same nesting with values to compare against (e.g. the paper's
            ``(mean, std)``), shown in an extra column.
        reference_label: heading of the reference column.
        views: novel views for the image grid (:class:`~octosplat.eval.figures.ViewPanel` or
            dicts with its fields).
        map_points: [N, 3] map points (world, metres) for the top view.
        map_labels: [N] class per map point.
        camera_path: [M, 3] executed camera positions in order.
        runtime: phase -> time (e.g. mean seconds per viewpoint).
        runtime_unit: unit of ``runtime`` values.
        runtime_total: elapsed total when phases overlap (default: their sum).
        fruits: ``fruits.csv`` rows (see :data:`~octosplat.eval.phenotyping.FRUITS_CSV_FIELDS`).
        notes: free lines appended at the end (skipped frames, warnings).
        max_fruit_rows: fruits listed in the report (all are in fruits.csv).
    """
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    md: list[str] = [f"# {title}", "", f"_Generated {_dt.datetime.now().isoformat(timespec='seconds')}_", ""]
    if summary:
        md += ["## Summary", "", metrics_table(summary).replace("| metric | value |", "| item | value |"), ""]
    if metrics:
        md += ["## Metrics", ""]
        for section, values in metrics.items():
            ref = (reference or {}).get(section)
            table = metrics_table(values, ref)
            if ref:
                table = table.replace("| reference |", f"| {reference_label} |", 1)
            md += [f"### {section}", "", table, ""]
    if views:
        save_png(view_grid(views), fig_dir / "views.png")
        md += [
            "## Novel views",
            "",
            "Reference frames and renderings at held-out poses (one row per view).",
            "",
            "![novel views](figures/views.png)",
            "",
        ]
    if map_points is not None and len(np.asarray(map_points).reshape(-1, 3)):
        save_png(top_view(map_points, map_labels, camera_path), fig_dir / "map_top.png")
        md += ["## Map (top view)", "", "![map top view](figures/map_top.png)", ""]
    if runtime:
        save_png(runtime_chart(runtime, unit=runtime_unit, total=runtime_total), fig_dir / "runtime.png")
        md += [
            "## Runtime",
            "",
            _runtime_table(runtime, runtime_unit, runtime_total),
            "",
            "![runtime](figures/runtime.png)",
            "",
        ]
    if fruits is not None:
        md += ["## Fruits", "", f"{len(fruits)} fruits found.", ""]
        if len(fruits):
            md += [_fruit_table(fruits, max_fruit_rows), ""]
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return write_text(out / "report.md", "\n".join(md))
