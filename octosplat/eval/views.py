"""Novel-view metrics at held-out poses: fruit-masked PSNR, SSIM and depth L1, and mIoU.

Compares what a backbone renders (:class:`~octosplat.core.interfaces.RenderOutput`) with the
reference frame observed at the same pose. Pure numpy/scipy; it renders nothing itself.

Which pixels count (the paper's protocol; "fruit" is :attr:`SemanticClass.FRUIT`):

* Reference labels and depth are ``frame.ground_truth`` in simulation; without ground truth
  (laboratory, greenhouse) they are the frame's own segmentation and sensor depth, and only
  labels with confidence > ``confidence_threshold`` (tau = 0.4) count.
* The **fruit mask** is: reference label == fruit, confident, and, with ``exclude_unrendered``
  (default, as in the reference evaluation), rendered depth > 0 (something was rendered there).
  How many reference fruit pixels were dropped for being unrendered is reported as
  ``fruit_coverage`` so that a sparse map cannot hide behind this rule.
* **PSNR** = 10 log10(1 / MSE), MSE pooled over the fruit mask and the 3 channels, colours in
  [0, 1] (rendered colour clipped to [0, 1]); MSE is floored at 1e-10 (PSNR <= 100 dB).
* **SSIM** (Wang et al. 2004; 11x11 Gaussian window, sigma 1.5, K1 = 0.01, K2 = 0.03, data range
  1, no padding) is computed on the **unmasked** rendered and reference images, giving an SSIM
  map whose entry at pixel x describes the window centred at x; SSIM is the mean of that map over
  the 3 channels and the window centres that lie in the fruit mask. Windows may include
  neighbouring non-fruit pixels (the structure around a fruit's edge counts), masked-out pixels
  are never zero-filled (zero-filling would score the masked-out area as a perfect match), and
  fruit pixels closer than 5 px to the image border have no full window and do not count.
* **Depth L1** = mean |rendered - reference| depth in metres over the fruit mask where the
  reference depth is finite, > 0 and <= ``max_depth`` (1.0 m, the mapping range).
* **mIoU** over background, fruit and leaf: rendered class = argmax of ``semantics``; pixels
  where the reference label is confident (and rendered, with ``exclude_unrendered``); per class
  IoU = TP / (TP + FP + FN); classes absent from both prediction and reference in a view are left
  out of that view's mean (``miou_protocol="all_pixels"``, the default). The published
  reference scripts instead score only pixels whose reference class is not background and
  average over the classes present in the reference (``miou_protocol="reference_foreground"``;
  background predicted on a fruit or leaf pixel still counts against that class).
* PSNR pools the squared error of the three channels; the reference scripts average three
  per-channel PSNRs, which is never lower (by Jensen's inequality) and usually within 0.1 dB.

A metric with no pixels to average over is ``None`` (never NaN); :func:`aggregate_view_metrics`
averages each metric over the views where it is defined and reports how many those were.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
from pydantic import Field
from scipy.ndimage import correlate1d

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig, RenderOutput
from octosplat.core.types import NUM_CLASSES, Frame, SemanticClass, valid_depth

MSE_FLOOR = 1e-10
"""Smallest MSE used in PSNR, so identical images give 100 dB instead of infinity."""

SSIM_K1, SSIM_K2 = 0.01, 0.03

__all__ = [
    "MetricSummary",
    "ViewMetrics",
    "ViewMetricsConfig",
    "ViewSummary",
    "aggregate_view_metrics",
    "confusion_matrix",
    "masked_psnr",
    "masked_ssim",
    "ssim_map",
    "view_metrics",
    "view_metrics_arrays",
]


class ViewMetricsConfig(PluginConfig):
    """How novel views are scored (the paper's protocol by default)."""

    fruit_class: int = Field(
        int(SemanticClass.FRUIT), description="Class id whose pixels PSNR/SSIM/depth use."
    )
    confidence_threshold: float = Field(
        0.4, ge=0.0, le=1.0, description="tau: reference labels count only with confidence above this."
    )
    max_depth: float = Field(
        1.0, gt=0.0, description="Reference depth beyond this (m) is ignored for depth L1."
    )
    exclude_unrendered: bool = Field(
        True, description="Ignore pixels where nothing was rendered (rendered depth <= 0)."
    )
    ssim_window: int = Field(11, ge=3, description="SSIM Gaussian window size in pixels (odd).")
    ssim_sigma: float = Field(1.5, gt=0.0, description="SSIM Gaussian window standard deviation in pixels.")
    miou_protocol: Literal["all_pixels", "reference_foreground"] = Field(
        "all_pixels",
        description="all_pixels: every confident pixel, classes seen in either image; reference_foreground: "
        "only non-background reference pixels, classes present in the reference.",
    )


@dataclass
class ViewMetrics:
    """Scores of one novel view.

    Attributes:
        psnr: fruit-masked PSNR in dB, or None without fruit pixels.
        ssim: fruit-masked SSIM in [-1, 1], or None without fruit window centres.
        depth_l1: mean absolute depth error over fruit pixels with valid reference depth, metres.
        miou: mean IoU over the scored classes (see ``miou_protocol``), or None.
        iou: [C] per-class IoU (background, fruit, leaf), None for a class not scored.
        fruit_pixels: pixels in the fruit mask (PSNR).
        ssim_pixels: fruit window centres used by SSIM.
        depth_pixels: pixels used by depth L1.
        reference_fruit_pixels: confident reference fruit pixels before dropping unrendered ones.
        fruit_coverage: fruit_pixels / reference_fruit_pixels, or None without reference fruit.
        confusion: [C, C] int64 counts, rows = reference class, columns = rendered class.
        nonfinite_render_values: NaN/inf entries in the render, replaced by 0 before scoring.
    """

    psnr: float | None
    ssim: float | None
    depth_l1: float | None
    miou: float | None
    iou: list[float | None]
    fruit_pixels: int
    ssim_pixels: int
    depth_pixels: int
    reference_fruit_pixels: int
    fruit_coverage: float | None
    confusion: np.ndarray = field(repr=False)
    nonfinite_render_values: int = 0

    def as_dict(self) -> dict:
        """Plain values (the confusion matrix as nested lists)."""
        d = asdict(self)
        d["confusion"] = self.confusion.tolist()
        return d


# ----------------------------------------------------------------------------- primitives


def masked_psnr(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float | None:
    """PSNR in dB over ``mask`` of colour images in [0, 1].

    Args:
        pred: [H, W, 3] float rendered colour.
        target: [H, W, 3] float reference colour.
        mask: [H, W] bool pixels to score.

    Returns:
        ``10 log10(1 / max(MSE, 1e-10))`` with MSE pooled over masked pixels and channels, or
        None when the mask is empty.
    """
    n = int(np.count_nonzero(mask))
    if n == 0:
        return None
    diff = pred[mask].astype(np.float64) - target[mask].astype(np.float64)
    mse = float(np.mean(diff * diff))
    return 10.0 * math.log10(1.0 / max(mse, MSE_FLOOR))


def _gaussian_1d(size: int, sigma: float) -> np.ndarray:
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2.0
    g = np.exp(-(x * x) / (2.0 * sigma * sigma))
    return g / g.sum()


def ssim_map(pred: np.ndarray, target: np.ndarray, window: int = 11, sigma: float = 1.5) -> np.ndarray:
    """Per-pixel, per-channel SSIM of two images with data range 1.

    Args:
        pred: [H, W, C] float image.
        target: [H, W, C] float image.
        window: odd Gaussian window size in pixels.
        sigma: window standard deviation in pixels.

    Returns:
        [H - window + 1, W - window + 1, C] float64: entry ``(i, j)`` is the SSIM of the window
        centred at pixel ``(i + window // 2, j + window // 2)`` (no padding). Empty when an
        image side is shorter than the window.

    Raises:
        ValidationError: for an even window.
    """
    if window % 2 == 0:
        raise ValidationError("ssim.window", window, "an odd window size")
    H, W = pred.shape[:2]
    if H < window or W < window:
        return np.zeros((max(H - window + 1, 0), max(W - window + 1, 0), pred.shape[2]))
    g = _gaussian_1d(window, sigma)
    pad = window // 2

    def blur(a: np.ndarray) -> np.ndarray:
        out = correlate1d(a, g, axis=0, mode="constant")
        out = correlate1d(out, g, axis=1, mode="constant")
        return out[pad : H - pad, pad : W - pad]

    x = pred.astype(np.float64)
    y = target.astype(np.float64)
    mu_x, mu_y = blur(x), blur(y)
    sxx = blur(x * x) - mu_x * mu_x
    syy = blur(y * y) - mu_y * mu_y
    sxy = blur(x * y) - mu_x * mu_y
    c1, c2 = SSIM_K1**2, SSIM_K2**2
    return ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))


def masked_ssim(
    pred: np.ndarray, target: np.ndarray, mask: np.ndarray, window: int = 11, sigma: float = 1.5
) -> tuple[float | None, int]:
    """Mean SSIM over window centres inside ``mask`` (see the module docstring).

    Args:
        pred: [H, W, 3] float rendered colour in [0, 1].
        target: [H, W, 3] float reference colour in [0, 1].
        mask: [H, W] bool window centres to average over.
        window: odd Gaussian window size.
        sigma: window standard deviation.

    Returns:
        ``(ssim or None, number of window centres used)``.
    """
    pad = window // 2
    H, W = mask.shape
    if H < window or W < window:
        return None, 0
    centres = np.zeros_like(mask, dtype=bool)
    centres[pad : H - pad, pad : W - pad] = mask[pad : H - pad, pad : W - pad]
    n = int(np.count_nonzero(centres))
    if n == 0:
        return None, 0
    # only windows centred on the mask matter: work on its bounding box grown by the window radius
    rows, cols = np.flatnonzero(centres.any(axis=1)), np.flatnonzero(centres.any(axis=0))
    y0, y1, x0, x1 = rows[0] - pad, rows[-1] + pad + 1, cols[0] - pad, cols[-1] + pad + 1
    smap = ssim_map(pred[y0:y1, x0:x1], target[y0:y1, x0:x1], window, sigma)
    return float(smap[centres[y0 + pad : y1 - pad, x0 + pad : x1 - pad]].mean()), n


def confusion_matrix(
    pred: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None, num_classes: int = NUM_CLASSES
) -> np.ndarray:
    """[C, C] int64 counts of (reference class, predicted class) over ``mask`` pixels.

    Labels outside ``[0, num_classes)`` are ignored.
    """
    p = pred.reshape(-1).astype(np.int64)
    t = target.reshape(-1).astype(np.int64)
    keep = (p >= 0) & (p < num_classes) & (t >= 0) & (t < num_classes)
    if mask is not None:
        keep &= mask.reshape(-1)
    idx = t[keep] * num_classes + p[keep]
    return np.bincount(idx, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def iou_from_confusion(cm: np.ndarray) -> list[float | None]:
    """Per-class IoU = TP / (TP + FP + FN) from a confusion matrix; None where the union is 0."""
    tp = np.diag(cm).astype(np.float64)
    union = cm.sum(0) + cm.sum(1) - np.diag(cm)
    return [float(tp[c] / union[c]) if union[c] > 0 else None for c in range(cm.shape[0])]


def _mean_defined(values: Sequence[float | None]) -> float | None:
    defined = [v for v in values if v is not None]
    return float(np.mean(defined)) if defined else None


# ----------------------------------------------------------------------------- one view


def _check_shape(name: str, a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != shape:
        raise ValidationError(name, f"shape {a.shape}", f"{list(shape)} like the reference frame")
    if not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
        raise ValidationError(name, f"dtype {a.dtype}", "a numeric array")
    return a


def _finite(a: np.ndarray) -> tuple[np.ndarray, int]:
    a = a.astype(np.float64, copy=False)
    bad = ~np.isfinite(a)
    n = int(np.count_nonzero(bad))
    if n:
        a = np.where(bad, 0.0, a)
    return a, n


def view_metrics_arrays(
    rgb: np.ndarray,
    depth: np.ndarray,
    semantics: np.ndarray,
    ref_rgb: np.ndarray,
    ref_depth: np.ndarray,
    ref_labels: np.ndarray,
    ref_confidence: np.ndarray | None = None,
    config: ViewMetricsConfig | None = None,
) -> ViewMetrics:
    """Score one rendered view against reference arrays.

    Args:
        rgb: [H, W, 3] float rendered colour in [0, 1] (clipped).
        depth: [H, W] float rendered z-depth in metres (<= 0 or NaN: nothing rendered).
        semantics: [H, W, C] float class scores, C = 3; the argmax is the rendered class.
        ref_rgb: [H, W, 3] uint8 reference colour.
        ref_depth: [H, W] float reference depth in metres (0, NaN, inf: no measurement).
        ref_labels: [H, W] int reference class per pixel.
        ref_confidence: [H, W] float confidence of ``ref_labels`` or None (all confident).
        config: scoring options (the paper's protocol by default).

    Returns:
        The view's metrics.

    Raises:
        ValidationError: naming the array whose shape or dtype does not fit.
    """
    cfg = config or ViewMetricsConfig()
    ref_rgb = np.asarray(ref_rgb)
    if ref_rgb.ndim != 3 or ref_rgb.shape[2] != 3:
        raise ValidationError("reference.rgb", f"shape {ref_rgb.shape}", "[H, W, 3]")
    H, W = ref_rgb.shape[:2]
    rgb = _check_shape("render.rgb", rgb, (H, W, 3))
    depth = _check_shape("render.depth", depth, (H, W))
    semantics = np.asarray(semantics)
    if semantics.ndim != 3 or semantics.shape[:2] != (H, W) or semantics.shape[2] != NUM_CLASSES:
        raise ValidationError("render.semantics", f"shape {semantics.shape}", f"[{H}, {W}, {NUM_CLASSES}]")
    ref_depth = _check_shape("reference.depth", ref_depth, (H, W))
    ref_labels = _check_shape("reference.labels", ref_labels, (H, W)).astype(np.int64)

    rgb, bad_rgb = _finite(rgb)
    depth, bad_depth = _finite(depth)
    semantics, bad_sem = _finite(semantics)
    rgb = np.clip(rgb, 0.0, 1.0)
    ref = ref_rgb.astype(np.float64) / 255.0 if ref_rgb.dtype == np.uint8 else ref_rgb.astype(np.float64)

    confident = np.ones((H, W), dtype=bool)
    if ref_confidence is not None:
        conf = _check_shape("reference.confidence", ref_confidence, (H, W))
        with np.errstate(invalid="ignore"):
            confident = np.nan_to_num(conf.astype(np.float64), nan=0.0) > cfg.confidence_threshold
    rendered = depth > 0.0 if cfg.exclude_unrendered else np.ones((H, W), dtype=bool)

    ref_fruit = (ref_labels == cfg.fruit_class) & confident
    fruit = ref_fruit & rendered
    n_ref_fruit = int(np.count_nonzero(ref_fruit))
    n_fruit = int(np.count_nonzero(fruit))

    psnr = masked_psnr(rgb, ref, fruit)
    ssim, n_ssim = masked_ssim(rgb, ref, fruit, cfg.ssim_window, cfg.ssim_sigma)

    with np.errstate(invalid="ignore"):
        rd = ref_depth.astype(np.float64)
        depth_ok = fruit & valid_depth(rd, cfg.max_depth)
    n_depth = int(np.count_nonzero(depth_ok))
    depth_l1 = float(np.abs(depth[depth_ok] - rd[depth_ok]).mean()) if n_depth else None

    pred_labels = np.argmax(semantics, axis=2)
    scored = confident & rendered
    if cfg.miou_protocol == "reference_foreground":
        scored &= ref_labels != int(SemanticClass.BACKGROUND)
    cm = confusion_matrix(pred_labels, ref_labels, scored)
    iou = iou_from_confusion(cm)
    if cfg.miou_protocol == "reference_foreground":
        present = cm.sum(axis=1) > 0
        iou = [v if present[c] else None for c, v in enumerate(iou)]

    return ViewMetrics(
        psnr=psnr,
        ssim=ssim,
        depth_l1=depth_l1,
        miou=_mean_defined(iou),
        iou=iou,
        fruit_pixels=n_fruit,
        ssim_pixels=n_ssim,
        depth_pixels=n_depth,
        reference_fruit_pixels=n_ref_fruit,
        fruit_coverage=(n_fruit / n_ref_fruit) if n_ref_fruit else None,
        confusion=cm,
        nonfinite_render_values=bad_rgb + bad_depth + bad_sem,
    )


def view_metrics(
    render: RenderOutput, reference: Frame, config: ViewMetricsConfig | None = None
) -> ViewMetrics:
    """Score ``render`` against the frame observed at the same held-out pose.

    Reference labels and depth come from ``reference.ground_truth`` when present (simulation),
    else from ``reference.labels`` / ``reference.confidence`` and ``reference.depth``.

    Raises:
        ValidationError: when the reference has neither ground truth nor labels, or shapes differ.
    """
    gt = reference.ground_truth
    if gt is not None:
        labels, confidence, ref_depth = gt.labels, None, gt.depth
    elif reference.labels is not None:
        labels, confidence, ref_depth = reference.labels, reference.confidence, reference.depth
    else:
        raise ValidationError("reference.labels", None, "ground truth or a segmented frame")
    return view_metrics_arrays(
        render.rgb, render.depth, render.semantics, reference.rgb, ref_depth, labels, confidence, config
    )


# ----------------------------------------------------------------------------- aggregate


@dataclass(frozen=True)
class MetricSummary:
    """One metric over views: mean, population std (ddof 0), median, and how many views counted."""

    mean: float | None
    std: float | None
    median: float | None
    count: int


@dataclass(frozen=True)
class ViewSummary:
    """Novel-view metrics over a set of views.

    Attributes:
        psnr, ssim, depth_l1, miou: per-view values summarised over the views where defined
            (the paper averages per view).
        dataset_iou: [C] IoU per class from the summed confusion matrix of all views.
        dataset_miou: mean of ``dataset_iou`` over the defined classes.
        num_views: views given.
        fruit_coverage: summary of per-view fruit coverage.
    """

    psnr: MetricSummary
    ssim: MetricSummary
    depth_l1: MetricSummary
    miou: MetricSummary
    fruit_coverage: MetricSummary
    dataset_iou: list[float | None]
    dataset_miou: float | None
    num_views: int

    def as_dict(self) -> dict:
        """Plain nested values."""
        return asdict(self)

    def means(self) -> dict[str, float | None]:
        """``{"psnr": mean, "ssim": ..., "depth_l1": ..., "miou": ...}`` for tables."""
        return {k: getattr(self, k).mean for k in ("psnr", "ssim", "depth_l1", "miou")}


def _summary(values: Sequence[float | None]) -> MetricSummary:
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return MetricSummary(None, None, None, 0)
    return MetricSummary(float(v.mean()), float(v.std()), float(np.median(v)), int(v.size))


def aggregate_view_metrics(views: Sequence[ViewMetrics]) -> ViewSummary:
    """Summarise per-view metrics (each metric over the views where it is defined)."""
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    for v in views:
        cm += v.confusion
    dataset_iou = iou_from_confusion(cm)
    return ViewSummary(
        psnr=_summary([v.psnr for v in views]),
        ssim=_summary([v.ssim for v in views]),
        depth_l1=_summary([v.depth_l1 for v in views]),
        miou=_summary([v.miou for v in views]),
        fruit_coverage=_summary([v.fruit_coverage for v in views]),
        dataset_iou=dataset_iou,
        dataset_miou=_mean_defined(dataset_iou),
        num_views=len(views),
    )
