"""Run-report figures drawn with matplotlib (Agg, no display): view grid, map top view, runtime.

Each ``*_figure`` function takes plain arrays / dicts and returns a ``matplotlib.figure.Figure``
on an Agg canvas; the matching short name (``view_grid``, ``top_view``, ...) returns the same
figure rasterised as a ``PIL.Image``. Nothing here reads a run or writes files
(:mod:`octosplat.eval.report` and :mod:`octosplat.pipeline.bench_report` do). pyplot is not
used, so there is no global figure state and no display is needed.

Colours: classes background / fruit / leaf are grey / red / green everywhere (:data:`CLASS_COLORS`);
depth uses viridis from near (dark blue) to far (yellow), black where there is no depth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from PIL import Image  # noqa: E402

from octosplat.core.types import CLASS_NAMES  # noqa: E402

CLASS_COLORS = np.array([[110, 110, 110], [228, 45, 45], [60, 175, 75]], dtype=np.uint8)
"""RGB colour per :class:`~octosplat.core.types.SemanticClass` (background, fruit, leaf)."""

PATH_COLOR = "#1e5ac8"
FIRST_COLOR = "#14a014"
LAST_COLOR = "#c81ea0"
DPI = 100
"""Pixels per inch of every rasterised figure (a figure of W inches is ``W * DPI`` pixels wide)."""

_VIRIDIS = matplotlib.colormaps["viridis"]

__all__ = [
    "CLASS_COLORS",
    "DPI",
    "ViewPanel",
    "colorize_depth",
    "colorize_labels",
    "figure_to_image",
    "fit_contents",
    "new_figure",
    "runtime_chart",
    "runtime_figure",
    "top_view",
    "top_view_figure",
    "view_grid",
    "view_grid_figure",
]


def new_figure(width_in: float, height_in: float) -> Figure:
    """An empty figure of ``width_in`` x ``height_in`` inches on an Agg canvas, constrained layout."""
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained", facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def fit_contents(fig: Figure, pad_in: float = 0.05) -> Figure:
    """Enlarge ``fig`` until everything drawn (legends, labels, titles) lies inside it.

    Constrained layout keeps artists apart but cannot make a legend that is wider than the
    figure fit; this grows the figure by the overflow, then lays it out again. Returns ``fig``.
    """
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    for _ in range(3):
        canvas.draw()
        box = fig.get_tightbbox(canvas.get_renderer())  # inches
        w, h = fig.get_size_inches()
        grow_w = max(0.0, -box.x0 + pad_in) + max(0.0, box.x1 - w + pad_in)
        grow_h = max(0.0, -box.y0 + pad_in) + max(0.0, box.y1 - h + pad_in)
        if grow_w <= 0.01 and grow_h <= 0.01:
            break
        fig.set_size_inches(w + grow_w, h + grow_h)
    return fig


def figure_to_image(fig: Figure) -> Image.Image:
    """Rasterise ``fig`` (after :func:`fit_contents`) to an RGB ``PIL.Image``, ``DPI`` pixels per inch.

    Pixel (u, v) of the image is display point (u, H - 1 - v) of the figure's transforms.
    """
    fit_contents(fig)
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return Image.fromarray(np.ascontiguousarray(rgba[..., :3]))


def _class_rgb(i: int) -> tuple[float, float, float]:
    return tuple(float(c) / 255.0 for c in CLASS_COLORS[i])  # type: ignore[return-value]


def _class_handles(counts: Sequence[int] | None = None) -> list[Patch]:
    return [
        Patch(
            facecolor=_class_rgb(i),
            label=name if counts is None else f"{name} ({counts[i]:,} points)",
        )
        for i, name in enumerate(CLASS_NAMES)
    ]


def to_uint8_rgb(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 from uint8 or float-in-[0, 1] colour (NaN -> 0, clipped)."""
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return a[..., :3]
    a = np.nan_to_num(a.astype(np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    return (np.clip(a[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint8 class colours of ``labels`` [H, W] int, or of the argmax of scores [H, W, C]."""
    a = np.asarray(labels)
    if a.ndim == 3:
        a = np.argmax(np.nan_to_num(a), axis=2)
    a = np.clip(a.astype(np.int64), 0, len(CLASS_COLORS) - 1)
    return CLASS_COLORS[a]


def _depth_range(depth: np.ndarray) -> tuple[float, float] | None:
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return None
    return float(np.percentile(d[ok], 2)), float(np.percentile(d[ok], 98))


def colorize_depth(depth: np.ndarray, near: float | None = None, far: float | None = None) -> np.ndarray:
    """[H, W, 3] uint8 viridis of ``depth`` [H, W] metres between ``near`` and ``far``.

    Pixels without depth (<= 0, NaN, inf) are black. The range defaults to the 2nd and 98th
    percentile of valid depth so one outlier does not wash the image out.
    """
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0)
    out = np.zeros((*d.shape, 3), dtype=np.uint8)
    if not valid.any():
        return out
    lo = float(np.percentile(d[valid], 2)) if near is None else near
    hi = float(np.percentile(d[valid], 98)) if far is None else far
    t = np.clip((d[valid] - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    out[valid] = (_VIRIDIS(t)[:, :3] * 255.0 + 0.5).astype(np.uint8)
    return out


# ----------------------------------------------------------------------------- view grid


@dataclass
class ViewPanel:
    """One novel view for the grid: rendered images beside the reference.

    Attributes:
        name: row label (e.g. ``"view 3"``).
        rgb: [H, W, 3] rendered colour (float in [0, 1] or uint8).
        gt_rgb: [H, W, 3] reference colour.
        semantics: [H, W, C] rendered class scores or [H, W] labels, or None.
        gt_labels: [H, W] reference labels, or None.
        depth: [H, W] rendered depth (m), or None.
        gt_depth: [H, W] reference depth (m), or None.
        caption: short text under the row label (e.g. ``"PSNR 16.2 dB"``).
    """

    name: str
    rgb: np.ndarray
    gt_rgb: np.ndarray
    semantics: np.ndarray | None = None
    gt_labels: np.ndarray | None = None
    depth: np.ndarray | None = None
    gt_depth: np.ndarray | None = None
    caption: str = ""
    extra: dict = field(default_factory=dict)


VIEW_COLUMNS = (
    "reference RGB",
    "rendered RGB",
    "reference classes",
    "rendered classes",
    "reference depth",
    "rendered depth",
)
"""Column titles of :func:`view_grid`, left to right."""


def _depth_masked(depth: np.ndarray) -> np.ma.MaskedArray:
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.ma.masked_where(~(np.isfinite(d) & (d > 0)), d)


def _empty_tile(ax: Axes, shape: tuple[int, ...]) -> None:
    ax.set_xlim(-0.5, shape[1] - 0.5)
    ax.set_ylim(shape[0] - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_facecolor("#f2f2f2")
    ax.text(0.5, 0.5, "n/a", ha="center", va="center", color="#999999", transform=ax.transAxes)


def view_grid_figure(panels: Sequence[ViewPanel | Mapping], tile_width: int = 220) -> Figure:
    """Rows of [reference RGB | rendered RGB | reference classes | rendered classes |
    reference depth | rendered depth] (:data:`VIEW_COLUMNS`), one row per panel.

    Columns a panel does not provide are drawn as grey "n/a" tiles. Both depths of a row share
    one colour range (the 2nd-98th percentile of the reference depth), shown by a colour bar in
    metres; pixels without depth are black. ``tile_width`` is the approximate tile width in pixels.
    """
    rows = [p if isinstance(p, ViewPanel) else ViewPanel(**p) for p in panels]
    aspect = 0.75
    for p in rows:
        h, w = np.asarray(p.gt_rgb).shape[:2]
        if w:
            aspect = h / w
            break
    tw = tile_width / DPI
    fig = new_figure(1.7 + len(VIEW_COLUMNS) * tw + 0.9, 0.9 + max(len(rows), 1) * (tw * aspect + 0.15))
    cmap = _VIRIDIS.with_extremes(bad="black")
    axes = fig.subplots(max(len(rows), 1), len(VIEW_COLUMNS), squeeze=False)
    for r, p in enumerate(rows):
        rng = None if p.gt_depth is None else _depth_range(p.gt_depth)
        near, far = rng if rng is not None else (None, None)
        tiles = [
            to_uint8_rgb(p.gt_rgb),
            to_uint8_rgb(p.rgb),
            None if p.gt_labels is None else colorize_labels(p.gt_labels),
            None if p.semantics is None else colorize_labels(p.semantics),
        ]
        shape = np.asarray(p.gt_rgb).shape[:2]
        depth_im = None
        for c, ax in enumerate(axes[r]):
            ax.set_xticks([])
            ax.set_yticks([])
            if c < 4:
                if tiles[c] is None:
                    _empty_tile(ax, shape)
                else:
                    ax.imshow(tiles[c], interpolation="nearest")
                continue
            d = p.gt_depth if c == 4 else p.depth
            if d is None:
                _empty_tile(ax, shape)
            else:
                depth_im = ax.imshow(
                    _depth_masked(d), cmap=cmap, vmin=near, vmax=far, interpolation="nearest"
                )
        if depth_im is not None:
            cb = fig.colorbar(depth_im, ax=axes[r, 4:].tolist(), shrink=0.9, aspect=12, pad=0.02)
            cb.set_label("depth [m]")
        label = p.name if not p.caption else f"{p.name}\n\n{p.caption}"
        axes[r, 0].set_ylabel(label, rotation=0, ha="right", va="center", labelpad=10, fontsize=10)
    for c, title in enumerate(VIEW_COLUMNS):
        axes[0, c].set_title(title, fontsize=10)
    fig.legend(
        handles=[
            *_class_handles(),
            Patch(facecolor="black", label="no depth (depth colour bars in metres)"),
        ],
        loc="outside lower center",
        ncol=4,
        fontsize=9,
        frameon=False,
    )
    return fig


def view_grid(panels: Sequence[ViewPanel | Mapping], tile_width: int = 220) -> Image.Image:
    """:func:`view_grid_figure` as an RGB image."""
    return figure_to_image(view_grid_figure(panels, tile_width))


# ----------------------------------------------------------------------------- top view


def _top_view_limits(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Limits around every point of ``xy`` [N, 2]: width to height between 3:1 and 1:1 (equal
    axes; a map taller than wide, such as rows side by side, gets square limits)."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) * 0.55, 0.05)
    half[1] = max(half[1], half[0] / 3)
    half[0] = max(half[0], half[1])
    return centre - half, centre + half


def top_view_figure(
    points: np.ndarray,
    labels: np.ndarray | None = None,
    camera_path: np.ndarray | None = None,
    size: int = 720,
    max_points: int = 200_000,
    seed: int = 0,
) -> Figure:
    """Map seen from above (world x right, y up, metres) with points by class and the camera path.

    The legend sits outside the plot on the right and lists each class with its number of map
    points (before any subsampling), then the camera path and its first / last view.

    Args:
        points: [N, 3] map points (Gaussian centres or voxel centres), world frame, metres.
        labels: [N] class per point, or None (all background).
        camera_path: [M, 3] camera positions in visiting order, or None.
        size: approximate width of the plot area in pixels.
        max_points: points drawn at most (a random subset, seeded; fruit drawn on top).
        seed: subset seed.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    L = (
        np.zeros(len(P), dtype=np.int64)
        if labels is None
        else np.asarray(labels).reshape(-1).astype(np.int64)
    )
    ok = np.isfinite(P).all(axis=1)
    P, L = P[ok], np.clip(L[ok], 0, len(CLASS_COLORS) - 1)
    C = np.zeros((0, 3)) if camera_path is None else np.asarray(camera_path, dtype=np.float64).reshape(-1, 3)
    C = C[np.isfinite(C).all(axis=1)]
    counts = [int((L == i).sum()) for i in range(len(CLASS_COLORS))]
    total = len(P)
    if len(P) > max_points:
        pick = np.random.default_rng(seed).choice(len(P), max_points, replace=False)
        P, L = P[pick], L[pick]
    xy = np.vstack([P[:, :2], C[:, :2]]) if len(P) + len(C) else np.zeros((1, 2))
    lo, hi = _top_view_limits(xy)
    w = size / DPI
    fig = new_figure(w + 2.9, w * (hi[1] - lo[1]) / (hi[0] - lo[0]) + 1.1)
    ax = fig.add_subplot()
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(True, color="#e4e4e4", linewidth=0.8, zorder=0)
    ax.set_axisbelow(True)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    shown = "" if len(P) == total else f", {len(P):,} drawn"
    ax.set_title(f"Map, top view (world frame): {total:,} points{shown}", fontsize=11)
    marker_s = 1.0 if len(P) > 50_000 else 3.0 if len(P) > 5_000 else 9.0
    for i in (0, 2, 1):  # fruit on top
        sel = L == i
        if sel.any():
            ax.scatter(
                P[sel, 0], P[sel, 1], s=marker_s, c=[_class_rgb(i)], marker="s", linewidths=0, zorder=2
            )
    if not total:
        ax.text(0.5, 0.5, "no map points", ha="center", va="center", color="#777777", transform=ax.transAxes)
    handles: list = _class_handles(counts)
    if len(C):
        ax.plot(C[:, 0], C[:, 1], "-o", color=PATH_COLOR, lw=1.6, ms=3.5, zorder=3)
        ax.plot(*C[0, :2], "o", color=FIRST_COLOR, ms=8, mec="white", zorder=4)
        ax.plot(*C[-1, :2], "o", color=LAST_COLOR, ms=8, mec="white", zorder=4)
        handles += [
            Line2D(
                [], [], color=PATH_COLOR, marker="o", ms=3.5, lw=1.6, label=f"camera path ({len(C)} views)"
            ),
            Line2D([], [], color=FIRST_COLOR, marker="o", ms=8, lw=0, mec="white", label="first view"),
            Line2D([], [], color=LAST_COLOR, marker="o", ms=8, lw=0, mec="white", label="last view"),
        ]
    fig.legend(handles=handles, loc="outside right upper", fontsize=9, frameon=False)
    return fig


def top_view(
    points: np.ndarray,
    labels: np.ndarray | None = None,
    camera_path: np.ndarray | None = None,
    size: int = 720,
    max_points: int = 200_000,
    seed: int = 0,
) -> Image.Image:
    """:func:`top_view_figure` as an RGB image."""
    return figure_to_image(top_view_figure(points, labels, camera_path, size, max_points, seed))


# ----------------------------------------------------------------------------- runtime chart


def _percent(v: float, total: float) -> str:
    p = 100 * v / total
    return "<1%" if 0 < p < 0.5 else f"{p:.0f}%"


def runtime_figure(
    phases: Mapping[str, float], unit: str = "s", title: str = "runtime per phase", total: float | None = None
) -> Figure:
    """One stacked horizontal bar: a segment per phase, in order, labelled with its share of ``total``.

    ``total`` defaults to the sum of the phases; pass the elapsed time when it differs. Time the
    phases do not cover is drawn as a hatched "other" segment; when phases overlap (their sum
    exceeds ``total``) the elapsed total is marked by a dashed line instead. Negative, NaN or
    missing values are left out.
    """
    items = [(str(k), float(v)) for k, v in phases.items() if v is not None and np.isfinite(v) and v >= 0]
    s = sum(v for _, v in items)
    total = s if total is None else float(total)
    fig = new_figure(8.0, 2.3 + 0.22 * ((len(items) + 2) // 3))
    ax = fig.add_subplot()
    ax.set_title(title, fontsize=11)
    if not items:
        ax.text(
            0.5, 0.5, "no timings recorded", ha="center", va="center", color="#777777", transform=ax.transAxes
        )
        ax.set_axis_off()
        return fig
    palette = matplotlib.colormaps["tab10"].colors
    left = 0.0
    span = max(s, total, 1e-12)
    for i, (name, v) in enumerate(items):
        share = f" ({_percent(v, total)})" if total > 0 else ""
        ax.barh(
            0,
            v,
            left=left,
            height=0.6,
            color=palette[i % len(palette)],
            label=f"{name}: {v:.3g}{share}",
        )
        if total > 0 and v / span > 0.06:
            ax.text(
                left + v / 2,
                0,
                f"{100 * v / total:.0f}%",
                ha="center",
                va="center",
                color="white",
                fontsize=9,
            )
        left += v
    if total > s * (1 + 1e-3) + 1e-12:
        rest = total - s
        ax.barh(0, rest, left=s, height=0.6, color="#dddddd", hatch="//", edgecolor="#aaaaaa", linewidth=0,
                label=f"other (not in a phase): {rest:.3g} ({_percent(rest, total)})")  # fmt: skip
    elif s > total * (1 + 1e-3) and total > 0:
        ax.axvline(total, color="black", ls="--", lw=1.2, label=f"elapsed total {total:.3g} (phases overlap)")
    ax.set_xlim(0, span * 1.02)
    ax.set_ylim(-0.6, 0.6)
    ax.set_yticks([])
    ax.set_xlabel(f"time [{unit}]   (total {total:.3g} {unit})")
    ax.grid(True, axis="x", color="#e4e4e4")
    ax.set_axisbelow(True)
    fig.legend(loc="outside lower center", ncol=min(3, len(items) + 1), fontsize=9, frameon=False)
    return fig


def runtime_chart(
    phases: Mapping[str, float], unit: str = "s", title: str = "runtime per phase", total: float | None = None
) -> Image.Image:
    """:func:`runtime_figure` as an RGB image."""
    return figure_to_image(runtime_figure(phases, unit, title, total))
