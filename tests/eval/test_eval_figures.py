"""Report figures (matplotlib, Agg): what is drawn where, and that nothing is cut off."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from octosplat.eval.comparison_figures import forest_figure, grouped_bar_figure
from octosplat.eval.figures import (
    CLASS_COLORS,
    ViewPanel,
    colorize_depth,
    colorize_labels,
    figure_to_image,
    fit_contents,
    new_figure,
    runtime_chart,
    runtime_figure,
    top_view,
    top_view_figure,
    view_grid_figure,
)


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


def _render(fig: Figure) -> np.ndarray:
    return np.asarray(figure_to_image(fig))


def _pixel(im: np.ndarray, ax, x: float, y: float, transform: str = "data") -> np.ndarray:
    """The image pixel at (x, y) in data (or axes) coordinates of ``ax``, after rendering."""
    t = ax.transData if transform == "data" else ax.transAxes
    u, v = t.transform((x, y))
    return im[int(round(im.shape[0] - 1 - v)), int(round(u))]


def _assert_inside(fig: Figure) -> None:
    """Every legend and text of ``fig`` lies within the rendered image."""
    figure_to_image(fig)
    renderer = fig.canvas.get_renderer()
    W, H = fig.canvas.get_width_height()
    artists = list(fig.legends) + [a.get_legend() for a in fig.axes if a.get_legend()]
    artists += [t for a in fig.axes for t in (a.title, a.xaxis.label, a.yaxis.label) if t.get_text()]
    assert artists
    for a in artists:
        box = a.get_window_extent(renderer)
        assert box.x0 >= -1 and box.y0 >= -1 and box.x1 <= W + 1 and box.y1 <= H + 1, (a, box, W, H)


def _legend_texts(fig: Figure) -> list[str]:
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def test_top_view_draws_classes_where_points_are_and_counts_them() -> None:
    fruit = np.array([[0.0, 0.0, 0.5]] * 50)
    leaf = np.array([[1.0, 0.0, 0.5]] * 50)
    fig = top_view_figure(np.vstack([fruit, leaf]), np.r_[np.ones(50), np.full(50, 2)], size=600)
    im = _render(fig)
    ax = fig.axes[0]
    assert tuple(_pixel(im, ax, 0.0, 0.0)) == tuple(CLASS_COLORS[1])  # fruit at x = 0
    assert tuple(_pixel(im, ax, 1.0, 0.0)) == tuple(CLASS_COLORS[2])  # leaf at x = 1
    u0, u1 = (ax.transData.transform((x, 0.0))[0] for x in (0.2, 0.8))
    row = im[int(round(im.shape[0] - 1 - ax.transData.transform((0.0, 0.0))[1])), int(u0) : int(u1)]
    assert not any(np.all(row == c, axis=-1).any() for c in CLASS_COLORS)  # nothing drawn between
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert _legend_texts(fig)[:3] == ["background (0 points)", "fruit (50 points)", "leaf (50 points)"]
    _assert_inside(fig)


def test_top_view_legend_with_large_counts_and_path_fits_inside() -> None:
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-2, 2, (70_000, 2)), np.zeros(70_000)]
    labels = np.zeros(70_000, np.int64)
    labels[:2708] = 2
    path = np.array([[-1.5, -0.8, 0.8], [0.0, -0.9, 0.8], [1.5, -0.8, 0.8]])
    fig = top_view_figure(pts, labels, path, max_points=20_000)
    im = _render(fig)
    texts = _legend_texts(fig)
    assert texts[0] == "background (67,292 points)"  # counts of the map, not of the drawn subset
    assert texts[3:] == ["camera path (3 views)", "first view", "last view"]
    assert "70,000 points, 20,000 drawn" in fig.axes[0].get_title()
    _assert_inside(fig)
    assert im.shape[1] == fig.canvas.get_width_height()[0]
    assert top_view(np.full((3, 3), np.nan)).width > 0  # nothing finite to draw still works


def test_top_view_of_rows_side_by_side_shows_every_row() -> None:
    # six rows 2 m long, 2 m apart along y: a map far taller than wide
    xs, ys = np.meshgrid(np.linspace(0.0, 2.0, 20), 2.0 * np.arange(6))
    pts = np.c_[xs.ravel(), ys.ravel(), np.full(xs.size, 0.5)]
    path = np.array([[1.0, -0.75, 0.8], [1.0, 9.25, 0.8]])
    ax = top_view_figure(pts, np.full(len(pts), 2), path).axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert y0 < -0.75 and y1 > 10.0 and x0 < 0.0 and x1 > 2.0
    assert (x1 - x0) == pytest.approx(y1 - y0)  # square, not cut to the width


def test_runtime_is_one_stacked_bar_proportional_to_the_phases() -> None:
    fig = runtime_figure({"a": 1.0, "b": 3.0}, unit="s / viewpoint")
    im = _render(fig)
    ax = fig.axes[0]
    bars = [p for p in ax.patches if p.get_width() > 0]
    assert [(p.get_x(), p.get_width()) for p in bars] == [(0.0, 1.0), (1.0, 3.0)]
    row = im[int(round(im.shape[0] - 1 - ax.transData.transform((0, 0.2))[1]))]  # above the % text
    blue, orange = (31, 119, 180), (255, 127, 14)
    wa, wb = np.all(row == blue, axis=-1).sum(), np.all(row == orange, axis=-1).sum()
    assert wb / wa == pytest.approx(3.0, rel=0.03)
    assert _legend_texts(fig) == ["a: 1 (25%)", "b: 3 (75%)"]
    assert ax.get_xlabel().startswith("time [s / viewpoint]")
    _assert_inside(fig)
    assert runtime_chart({}).width > 100  # nothing recorded still draws


def test_runtime_shows_time_outside_the_phases_and_overlap() -> None:
    fig = runtime_figure({"planning": 1.0, "mapping": 2.0}, total=4.0)
    assert _legend_texts(fig)[-1] == "other (not in a phase): 1 (25%)"
    assert sum(p.get_width() for p in fig.axes[0].patches) == pytest.approx(4.0)
    assert _legend_texts(runtime_figure({"a": 0.001, "b": 10.0}))[0] == "a: 0.001 (<1%)"
    fig = runtime_figure({"occupancy": 2.0, "splats": 2.0}, total=3.0)
    assert "elapsed total 3 (phases overlap)" in [t.get_text() for t in fig.legends[0].get_texts()]
    _assert_inside(fig)


def test_view_grid_places_reference_and_rendering() -> None:
    p = _panel()
    p.rgb = np.ones((30, 40, 3))  # white rendering
    p.depth = None
    fig = view_grid_figure([p, _panel(1)], tile_width=120)
    im = _render(fig)
    axes = fig.axes
    assert tuple(_pixel(im, axes[0], 0.5, 0.5, "axes")) == (0, 150, 0)  # reference RGB
    assert tuple(_pixel(im, axes[1], 0.5, 0.5, "axes")) == (255, 255, 255)  # rendered RGB
    assert tuple(_pixel(im, axes[2], 20, 15)) == tuple(CLASS_COLORS[1])  # fruit square in the labels
    assert tuple(_pixel(im, axes[2], 2, 2)) == tuple(CLASS_COLORS[2])
    assert axes[5].texts[0].get_text() == "n/a"  # row 0 has no rendered depth
    assert [a.get_title() for a in axes[:6]][0] == "reference RGB"
    assert any(a.get_ylabel() == "depth [m]" for a in axes)  # the depth colour bar, in metres
    _assert_inside(fig)


def test_fit_contents_grows_a_figure_whose_legend_is_too_wide() -> None:
    fig = new_figure(2.0, 2.0)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], label="a legend entry far wider than a two-inch figure can hold")
    fig.legend(loc="outside lower center")
    fit_contents(fig)
    assert fig.get_size_inches()[0] > 3.0
    _assert_inside(fig)


def test_colour_maps() -> None:
    d = np.array([[0.0, np.nan, 0.5, 1.0]])
    c = colorize_depth(d, 0.5, 1.0)
    assert (c[0, 0] == 0).all() and (c[0, 1] == 0).all()  # no depth -> black
    assert tuple(c[0, 2]) == (68, 1, 84) and tuple(c[0, 3]) == (253, 231, 37)  # viridis ends
    assert (colorize_depth(np.zeros((2, 2))) == 0).all()
    assert np.array_equal(colorize_labels(np.array([[0, 1, 2]])), CLASS_COLORS[None, [0, 1, 2]])
    assert np.array_equal(colorize_labels(np.eye(3)[None]), CLASS_COLORS[None, [0, 1, 2]])


def test_grouped_bars_heights_labels_and_missing_values() -> None:
    fig = grouped_bar_figure(
        ["none/none", "seg/depth"],
        {"base": [0.5, None], "ours": [0.9, 0.8]},
        errors={"ours": [0.05, 0.02]},
        ylabel="F1",
        ylim=(0.0, 1.05),
    )
    ax = fig.axes[0]
    heights = [round(p.get_height(), 6) for p in ax.patches]
    assert heights == [0.5, 0.0, 0.9, 0.8]
    assert [t.get_text() for t in ax.texts] == ["0.50", "n/a", "0.90", "0.80"]
    assert ax.texts[2].xy[1] == pytest.approx(0.95)  # label above the error bar
    assert [t.get_text() for t in ax.get_xticklabels()] == ["none/none", "seg/depth"]
    _render(fig)
    _assert_inside(fig)


def test_forest_plot_panels_intervals_targets_and_colours() -> None:
    rows = [
        {"name": "seg - none", "metric": "f1", "n": 3, "mean": -0.02, "ci95": [-0.04, 0.0],
         "per_scene": {"a": -0.01, "b": -0.02, "c": -0.03}, "target": {"op": ">=", "value": -0.03},
         "met": False},
        {"name": "ours - vanilla", "metric": "f1", "n": 3, "mean": 0.1, "ci95": [0.05, 0.15], "met": True},
        {"name": "hybrid - baseline", "metric": "total_s", "n": 1, "mean": -6.5, "ci95": None, "met": None},
    ]  # fmt: skip
    fig = forest_figure(rows)
    im = _render(fig)
    f1_ax, s_ax = fig.axes[0], fig.axes[1]
    assert f1_ax.get_xlabel() == "difference a \u2212 b in f1" and s_ax.get_xlabel().endswith("total_s")
    assert [t.get_text() for t in f1_ax.get_yticklabels()] == ["seg - none, n=3", "ours - vanilla, n=3"]
    segs = [seg for c in f1_ax.collections if hasattr(c, "get_segments") for seg in c.get_segments()]
    spans = {(round(s[0][0], 6), round(s[1][0], 6), round(s[0][1], 6)) for s in segs}
    assert (-0.04, 0.0, 1.0) in spans and (0.05, 0.15, 0.0) in spans  # interval lines at their rows
    assert any(np.allclose([s[0][0], s[1][0]], -0.03) for s in segs)  # dashed target tick
    assert tuple(_pixel(im, f1_ax, -0.02, 1)) == (208, 48, 48)  # not met: red dot
    assert tuple(_pixel(im, f1_ax, 0.1, 0)) == (42, 157, 58)  # met: green dot
    right = [t.get_text() for t in fig.axes[2].get_yticklabels()]  # the twin axis of the f1 panel
    assert right == ["-0.02  [-0.04, 0]", "0.1  [0.05, 0.15]"]
    _assert_inside(fig)
