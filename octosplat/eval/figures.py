"""Report figures drawn with Pillow only: image grids, a top view of the map, a runtime bar chart.

Every function takes plain arrays / dicts and returns a ``PIL.Image``; nothing here reads a run
or writes files (:mod:`octosplat.eval.report` does). matplotlib is not a dependency.

Colours: classes background / fruit / leaf are grey / red / green everywhere (:data:`CLASS_COLORS`);
depth uses a viridis ramp from near (dark blue) to far (yellow), black where there is no depth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from octosplat.core.types import CLASS_NAMES

CLASS_COLORS = np.array([[110, 110, 110], [228, 45, 45], [60, 175, 75]], dtype=np.uint8)
"""RGB colour per :class:`~octosplat.core.types.SemanticClass` (background, fruit, leaf)."""

BG = (255, 255, 255)
INK = (30, 30, 30)
GRID = (225, 225, 225)
PATH_COLOR = (30, 90, 200)

_VIRIDIS = np.array(
    [[68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
     [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37]],
    dtype=np.float64,
)  # fmt: skip

__all__ = [
    "CLASS_COLORS",
    "ViewPanel",
    "colorize_depth",
    "colorize_labels",
    "font",
    "runtime_chart",
    "top_view",
    "view_grid",
]


@cache
def font(size: int = 14) -> ImageFont.ImageFont:
    """Pillow's bundled scalable font at ``size`` px (bitmap fallback on old Pillow)."""
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _text_size(draw: ImageDraw.ImageDraw, text: str, f: ImageFont.ImageFont) -> tuple[int, int]:
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=f)
    return int(x1 - x0), int(y1 - y0)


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
    t = np.clip((d[valid] - lo) / max(hi - lo, 1e-9), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(t.astype(np.int64), len(_VIRIDIS) - 2)
    w = (t - i)[:, None]
    out[valid] = (_VIRIDIS[i] * (1 - w) + _VIRIDIS[i + 1] * w + 0.5).astype(np.uint8)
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


def _fit(img: np.ndarray, width: int) -> Image.Image:
    im = Image.fromarray(img)
    if im.width != width:
        h = max(1, round(im.height * width / im.width))
        im = im.resize(
            (width, h), Image.Resampling.NEAREST if im.width < width else Image.Resampling.BILINEAR
        )
    return im


def view_grid(panels: Sequence[ViewPanel | Mapping], tile_width: int = 220) -> Image.Image:
    """Rows of [reference RGB | rendered RGB | reference semantics | rendered semantics |
    reference depth | rendered depth], with column titles and a label per row.

    Columns a panel does not provide are drawn as empty tiles. Both depths of a row share one
    colour range (that of the reference) so they can be compared.
    """
    rows = [p if isinstance(p, ViewPanel) else ViewPanel(**p) for p in panels]
    titles = ["reference RGB", "rendered RGB", "reference classes", "rendered classes",
              "reference depth", "rendered depth"]  # fmt: skip
    f, fs = font(15), font(13)
    label_w, head_h, pad = 150, 28, 6
    tiles: list[list[Image.Image | None]] = []
    ranges: list[tuple[float, float] | None] = []
    for p in rows:
        gt_d = None if p.gt_depth is None else np.asarray(p.gt_depth, dtype=np.float64)
        near = far = None
        if gt_d is not None:
            ok = np.isfinite(gt_d) & (gt_d > 0)
            if ok.any():
                near, far = float(np.percentile(gt_d[ok], 2)), float(np.percentile(gt_d[ok], 98))
        ranges.append(None if near is None else (near, far))
        imgs = [
            to_uint8_rgb(p.gt_rgb),
            to_uint8_rgb(p.rgb),
            None if p.gt_labels is None else colorize_labels(p.gt_labels),
            None if p.semantics is None else colorize_labels(p.semantics),
            None if gt_d is None else colorize_depth(gt_d, near, far),
            None if p.depth is None else colorize_depth(p.depth, near, far),
        ]
        tiles.append([None if a is None else _fit(a, tile_width) for a in imgs])
    tile_h = max([t.height for r in tiles for t in r if t is not None] or [tile_width * 3 // 4])
    W = label_w + len(titles) * (tile_width + pad) + pad
    H = head_h + len(rows) * (tile_h + pad) + pad
    H = max(H, head_h + 40)
    canvas = Image.new("RGB", (W, H + 24), BG)
    draw = ImageDraw.Draw(canvas)
    for c, t in enumerate(titles):
        tw, _ = _text_size(draw, t, f)
        x = label_w + c * (tile_width + pad) + (tile_width - tw) // 2
        draw.text((x, 6), t, fill=INK, font=f)
    lx, ly = label_w, H + 2
    for i, name in enumerate(CLASS_NAMES):
        draw.rectangle([lx, ly + 3, lx + 11, ly + 14], fill=tuple(int(c) for c in CLASS_COLORS[i]))
        draw.text((lx + 16, ly), name, fill=INK, font=fs)
        lx += 16 + _text_size(draw, name, fs)[0] + 18
    note = "depth: near (dark blue) to far (yellow), black = no depth; both depths share the reference range"
    draw.text((lx + 12, ly), note, fill=(90, 90, 90), font=fs)
    for r, (p, row) in enumerate(zip(rows, tiles)):
        y = head_h + r * (tile_h + pad)
        draw.text((8, y + 4), p.name, fill=INK, font=f)
        for k, line in enumerate(p.caption.split("\n") if p.caption else []):
            draw.text((8, y + 26 + 17 * k), line, fill=(80, 80, 80), font=fs)
        for c, tile in enumerate(row):
            x = label_w + c * (tile_width + pad)
            if tile is None:
                draw.rectangle([x, y, x + tile_width - 1, y + tile_h - 1], outline=GRID, fill=(245, 245, 245))
                draw.text((x + 8, y + 8), "n/a", fill=(160, 160, 160), font=fs)
            else:
                canvas.paste(tile, (x, y))
        if ranges[r] is not None and row[4] is not None:
            t = f"{ranges[r][0]:.2f} - {ranges[r][1]:.2f} m"
            x = label_w + 4 * (tile_width + pad)
            tw, th = _text_size(draw, t, fs)
            draw.rectangle([x + 3, y + tile_h - th - 10, x + tw + 11, y + tile_h - 3], fill=(255, 255, 255))
            draw.text((x + 7, y + tile_h - th - 9), t, fill=INK, font=fs)
    return canvas


# ----------------------------------------------------------------------------- top view


def _nice_step(span: float, target: int = 6) -> float:
    raw = span / max(target, 1)
    mag = 10 ** np.floor(np.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 5, 10):
        if raw <= m * mag:
            return float(m * mag)
    return float(10 * mag)


def top_view(
    points: np.ndarray,
    labels: np.ndarray | None = None,
    camera_path: np.ndarray | None = None,
    size: int = 720,
    max_points: int = 200_000,
    seed: int = 0,
) -> Image.Image:
    """Map seen from above (world x right, y up) with points by class and the camera path.

    Args:
        points: [N, 3] map points (Gaussian centres or voxel centres), world frame, metres.
        labels: [N] class per point, or None (all drawn grey).
        camera_path: [M, 3] camera positions in visiting order, or None.
        size: width of the plot area in pixels.
        max_points: points drawn at most (a random subset, seeded, fruit drawn last).
        seed: subset seed.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    L = (
        np.zeros(len(P), dtype=np.int64)
        if labels is None
        else np.asarray(labels).reshape(-1).astype(np.int64)
    )
    ok = np.isfinite(P).all(axis=1)
    P, L = P[ok], L[ok]
    C = np.zeros((0, 3)) if camera_path is None else np.asarray(camera_path, dtype=np.float64).reshape(-1, 3)
    C = C[np.isfinite(C).all(axis=1)]
    if len(P) > max_points:
        pick = np.random.default_rng(seed).choice(len(P), max_points, replace=False)
        P, L = P[pick], L[pick]
    xy = np.vstack([P[:, :2], C[:, :2]]) if len(P) + len(C) else np.zeros((1, 2))
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) * 0.55, 0.05)
    half[1] = np.clip(half[1], half[0] / 3, half[0])  # aspect between 3:1 and 1:1, equal axes
    half[0] = max(half[0], half[1])
    lo, hi = centre - half, centre + half
    margin_l, margin_b, margin_t, legend_w = 60, 46, 34, 150
    plot = size
    scale = plot / (hi[0] - lo[0])
    plot_h = int(round((hi[1] - lo[1]) * scale))
    Wc, Hc = margin_l + plot + legend_w, margin_t + max(plot_h, 180) + margin_b
    canvas = Image.new("RGB", (Wc, Hc), BG)
    draw = ImageDraw.Draw(canvas)
    f, fs = font(15), font(13)

    def px(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return margin_l + (x - lo[0]) * scale, margin_t + plot_h - (y - lo[1]) * scale

    step = _nice_step(hi[0] - lo[0])
    for k in np.arange(np.ceil(lo[0] / step), np.floor(hi[0] / step) + 1) * step:
        x, _ = px(np.array(k), np.array(0.0))
        draw.line([(x, margin_t), (x, margin_t + plot_h)], fill=GRID)
        t = f"{k:g}"
        draw.text((x - _text_size(draw, t, fs)[0] / 2, margin_t + plot_h + 6), t, fill=INK, font=fs)
    for k in np.arange(np.ceil(lo[1] / step), np.floor(hi[1] / step) + 1) * step:
        _, y = px(np.array(0.0), np.array(k))
        draw.line([(margin_l, y), (margin_l + plot, y)], fill=GRID)
        t = f"{k:g}"
        draw.text((margin_l - 8 - _text_size(draw, t, fs)[0], y - 7), t, fill=INK, font=fs)
    draw.rectangle([margin_l, margin_t, margin_l + plot, margin_t + plot_h], outline=(150, 150, 150))
    draw.text((margin_l + plot / 2 - 30, margin_t + plot_h + 24), "x [m]", fill=INK, font=f)
    draw.text((8, margin_t - 26), "y [m]   (top view)", fill=INK, font=f)

    order = np.argsort(L == 1, kind="stable")  # fruit on top
    x, y = px(P[order, 0], P[order, 1])
    img = np.asarray(canvas).copy()
    cols = CLASS_COLORS[np.clip(L[order], 0, len(CLASS_COLORS) - 1)]
    r = 1 if len(P) > 20000 else 2
    for dx in range(-r + 1, r):
        for dy in range(-r + 1, r):
            xi = np.clip(np.round(x).astype(int) + dx, margin_l + 1, margin_l + plot - 1)
            yi = np.clip(np.round(y).astype(int) + dy, margin_t + 1, margin_t + plot_h - 1)
            img[yi, xi] = cols
    canvas = Image.fromarray(img)
    draw = ImageDraw.Draw(canvas)
    if len(C):
        cx, cy = px(C[:, 0], C[:, 1])
        pts = list(zip(cx.tolist(), cy.tolist()))
        if len(pts) > 1:
            draw.line(pts, fill=PATH_COLOR, width=2)
        for i, (u, v) in enumerate(pts):
            rad = 5 if i in (0, len(pts) - 1) else 3
            fill = (20, 160, 20) if i == 0 else (200, 30, 160) if i == len(pts) - 1 else PATH_COLOR
            draw.ellipse([u - rad, v - rad, u + rad, v + rad], fill=fill, outline=BG)
    lx, ly = margin_l + plot + 16, margin_t + 4
    entries = [
        (tuple(int(c) for c in CLASS_COLORS[i]), CLASS_NAMES[i], int((L == i).sum())) for i in range(3)
    ]
    for col, name, n in entries:
        draw.rectangle([lx, ly + 3, lx + 12, ly + 15], fill=col)
        draw.text((lx + 18, ly), f"{name} ({n})", fill=INK, font=fs)
        ly += 22
    if len(C):
        for col, name in (
            (PATH_COLOR, "camera path"),
            ((20, 160, 20), "first view"),
            ((200, 30, 160), "last view"),
        ):
            draw.ellipse([lx + 1, ly + 4, lx + 11, ly + 14], fill=col)
            draw.text((lx + 18, ly), name, fill=INK, font=fs)
            ly += 22
    return canvas


# ----------------------------------------------------------------------------- runtime chart


def runtime_chart(
    phases: Mapping[str, float], unit: str = "s", title: str = "runtime per phase", total: float | None = None
) -> Image.Image:
    """Horizontal bars, one per phase, labelled with the value and its share of ``total``.

    ``total`` defaults to the sum of the phases; pass the wall time when phases overlap (the
    occupancy and splat mapping run in parallel), so shares are of the real elapsed time.
    """
    items = [(str(k), float(v)) for k, v in phases.items() if v is not None and np.isfinite(v) and v >= 0]
    f, fs = font(15), font(13)
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    name_w = max([_text_size(probe, k, fs)[0] for k, _ in items] + [60]) + 16
    bar_w, bar_h, gap, top = 420, 22, 10, 40
    W = name_w + bar_w + 170
    H = top + max(len(items), 1) * (bar_h + gap) + 16
    canvas = Image.new("RGB", (W, H), BG)
    draw = ImageDraw.Draw(canvas)
    draw.text((10, 10), title, fill=INK, font=f)
    total = sum(v for _, v in items) if total is None else float(total)
    vmax = max([v for _, v in items] + [1e-12])
    palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
    if not items:
        draw.text((10, top), "no timings recorded", fill=(120, 120, 120), font=fs)
    for i, (name, v) in enumerate(items):
        y = top + i * (bar_h + gap)
        draw.text((name_w - 8 - _text_size(draw, name, fs)[0], y + 4), name, fill=INK, font=fs)
        w = max(1, round(bar_w * v / vmax))
        draw.rectangle([name_w, y, name_w + w, y + bar_h], fill=palette[i % len(palette)])
        share = f" ({100 * v / total:.0f}%)" if total > 0 else ""
        draw.text((name_w + w + 8, y + 4), f"{v:.3g} {unit}{share}", fill=INK, font=fs)
    return canvas
