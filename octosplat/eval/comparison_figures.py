"""Figures that compare conditions: grouped bars per condition, forest plot of paired differences.

Same conventions as :mod:`octosplat.eval.figures`: ``*_figure`` returns a matplotlib ``Figure``
on an Agg canvas, the short name returns it rasterised as a ``PIL.Image``; nothing is written.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from PIL import Image

from octosplat.eval.figures import figure_to_image, new_figure

__all__ = ["forest_figure", "forest_plot", "grouped_bar_figure", "grouped_bars"]


# ----------------------------------------------------------------------------- grouped bars


def grouped_bar_figure(
    groups: Sequence[str],
    series: Mapping[str, Sequence[float | None]],
    errors: Mapping[str, Sequence[float | None]] | None = None,
    colors: Mapping[str, str] | None = None,
    ylabel: str = "",
    xlabel: str = "",
    title: str = "",
    ylim: tuple[float, float] | None = None,
) -> Figure:
    """Vertical bars grouped by ``groups`` (x), one bar per series, value written above each bar.

    Args:
        groups: the x categories.
        series: name -> one value per group (None: no bar, "n/a" written instead).
        errors: name -> one error half-width per group (drawn as error bars), optional.
        colors: name -> matplotlib colour, optional.
        ylabel, xlabel, title: axis labels (with units) and title.
        ylim: y range, default from the data.
    """
    fig = new_figure(max(6.4, 1.2 + 1.3 * len(groups)), 4.0)
    ax = fig.add_subplot()
    x = np.arange(len(groups), dtype=np.float64)
    n = max(len(series), 1)
    width = 0.8 / n
    for k, (name, vals) in enumerate(series.items()):
        xs = x - 0.4 + width * (k + 0.5)
        v = np.array([np.nan if a is None else float(a) for a in vals])
        err = None
        if errors is not None and name in errors:
            err = np.array([np.nan if e is None else float(e) for e in errors[name]])
        color = None if colors is None else colors.get(name)
        bars = ax.bar(xs, np.nan_to_num(v), width * 0.92, yerr=err, capsize=3, color=color, label=name)
        del bars
        top = v if err is None else v + np.nan_to_num(err)
        for xi, a, t in zip(xs, v, top):
            label = "n/a" if np.isnan(a) else f"{a:.2f}"
            y = 0.0 if np.isnan(a) else t
            ax.annotate(label, (xi, y), xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                        fontsize=8, color="#888888" if np.isnan(a) else "black")  # fmt: skip
    ax.set_xticks(x, list(groups))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.grid(True, axis="y", color="#e4e4e4")
    ax.set_axisbelow(True)
    fig.legend(loc="outside right upper", fontsize=9, frameon=False)
    return fig


def grouped_bars(groups: Sequence[str], series: Mapping[str, Sequence[float | None]], **kw) -> Image.Image:
    """:func:`grouped_bar_figure` as an RGB image."""
    return figure_to_image(grouped_bar_figure(groups, series, **kw))


# ----------------------------------------------------------------------------- forest plot


_MET_COLOUR = {True: "#2a9d3a", False: "#d03030", None: "#666666"}
_TARGET_COLOUR = "#c07000"


def _num(v: float) -> str:
    return f"{v:.3g}"


def _row_label(r: Mapping) -> str:
    return f"{r.get('name', '?')}" + (f", n={r['n']}" if r.get("n") is not None else "")


def _forest_panel(ax: Axes, rows: Sequence[Mapping], metric: str, xlabel: str) -> None:
    """One metric's rows on ``ax`` (top to bottom), with mean [interval] written on the right."""
    ax.axvline(0.0, color="#444444", lw=1.0, zorder=1)
    ys = list(range(len(rows) - 1, -1, -1))
    right = []
    for y, r in zip(ys, rows):
        per = [float(v) for v in (r.get("per_scene") or {}).values() if v is not None]
        if per:
            jitter = np.linspace(-0.15, 0.15, len(per)) if len(per) > 1 else np.zeros(1)
            ax.scatter(
                per, y + jitter, s=14, facecolors="none", edgecolors="#9a9a9a", linewidths=0.8, zorder=2
            )
        ci = r.get("ci95")
        has_ci = ci is not None and None not in ci
        if has_ci:
            lo, hi = float(ci[0]), float(ci[1])
            ax.hlines(y, lo, hi, color="#222222", lw=2.0, zorder=3)
            ax.vlines([lo, hi], y - 0.12, y + 0.12, color="#222222", lw=2.0, zorder=3)
        mean = r.get("mean")
        if mean is not None:
            colour = _MET_COLOUR.get(r.get("met"), _MET_COLOUR[None])
            ax.plot(float(mean), y, "o", ms=8, color=colour, mec="white", zorder=4)
        t = r.get("target")
        if t and t.get("value") is not None:
            ax.vlines(
                float(t["value"]), y - 0.4, y + 0.4, colors=_TARGET_COLOUR, linestyles="--", lw=1.5, zorder=2
            )
        text = "-" if mean is None else _num(float(mean))
        text += f"  [{_num(lo)}, {_num(hi)}]" if has_ci else "  (no interval)"
        right.append(text)
    labels = [_row_label(r) for r in rows]
    ax.set_yticks(ys, labels)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.margins(x=0.08)
    twin = ax.twinx()
    twin.set_ylim(ax.get_ylim())
    twin.set_yticks(ys, right, fontsize=9)
    twin.tick_params(length=0)
    ax.set_xlabel(xlabel or (metric if "a/b" in metric else f"difference a \u2212 b in {metric}"))
    ax.grid(True, axis="x", color="#e4e4e4")
    ax.set_axisbelow(True)


def forest_figure(rows: Sequence[Mapping], title: str = "paired differences", xlabel: str = "") -> Figure:
    """A forest plot: one row per paired difference, mean dot with its interval as a line.

    Rows are grouped by ``metric`` into stacked panels, each with its own x axis (differences of
    F1 and of seconds do not share a scale). Each row is a mapping with ``name``, ``mean``, and
    optionally ``metric``, ``n``, ``ci95`` (``[lo, hi]`` or None), ``per_scene`` (scene ->
    difference, drawn as small open circles), ``target`` (``{"op", "value"}`` or None, drawn as a
    dashed tick) and ``met`` (dot colour: green met, red not met, grey not judged). A solid
    vertical line marks zero difference; the mean and interval are written on the right.

    Args:
        rows: the paired differences, in display order within each metric.
        title: figure title.
        xlabel: x label of every panel (default ``"difference a - b in <metric>"``).
    """
    groups: dict[str, list[Mapping]] = {}
    for r in rows:
        groups.setdefault(str(r.get("metric") or "value"), []).append(r)
    sizes = [len(g) for g in groups.values()] or [1]
    # room for the row labels (left) and the numbers (right, about 30 characters) beside the plot
    label_in = 0.075 * max([len(_row_label(r)) for r in rows] or [10])
    fig = new_figure(max(8.0, 6.8 + label_in), 1.2 + sum(0.5 * n + 0.75 for n in sizes))
    fig.suptitle(title, fontsize=11)
    axes = fig.subplots(len(sizes), 1, squeeze=False, height_ratios=[n + 1.2 for n in sizes])[:, 0]
    for ax, (metric, group) in zip(axes, groups.items()):
        _forest_panel(ax, group, metric, xlabel)
    if not groups:
        axes[0].text(0.5, 0.5, "no paired differences", ha="center", va="center", transform=axes[0].transAxes)
        axes[0].set_axis_off()
        return fig
    handles = [
        Line2D([], [], color="#222222", lw=2, label="95% interval"),
        Line2D([], [], marker="o", lw=0, color=_MET_COLOUR[True], ms=7, label="mean, target met"),
        Line2D([], [], marker="o", lw=0, color=_MET_COLOUR[False], ms=7, label="mean, target not met"),
        Line2D([], [], marker="o", lw=0, color=_MET_COLOUR[None], ms=7, label="mean, not judged"),
        Line2D([], [], marker="o", lw=0, mfc="none", mec="#9a9a9a", ms=5, label="per scene"),
        Line2D([], [], color=_TARGET_COLOUR, ls="--", lw=1.5, label="target"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    return fig


def forest_plot(rows: Sequence[Mapping], title: str = "paired differences", xlabel: str = "") -> Image.Image:
    """:func:`forest_figure` as an RGB image."""
    return figure_to_image(forest_figure(rows, title, xlabel))
