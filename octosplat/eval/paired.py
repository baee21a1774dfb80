"""Paired differences between two conditions over the same scenes, with a confidence interval.

A pure function of per-scene numbers (no runs, no files): the bench pairs two experiments on the
scenes both finished and reports the mean difference ``a - b`` with a Student t or a percentile
bootstrap interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy import stats

from octosplat.core.errors import ValidationError

METHODS = ("t", "bootstrap")
"""Interval methods :func:`paired_difference` accepts."""
BOOTSTRAP_RESAMPLES = 10_000
"""Resamples of the percentile bootstrap."""

__all__ = ["BOOTSTRAP_RESAMPLES", "METHODS", "paired_difference"]


def _finite(v: object) -> bool:
    return (
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
    )


def paired_difference(
    a: Mapping[str, float],
    b: Mapping[str, float],
    method: str = "t",
    confidence: float = 0.95,
    seed: int = 0,
) -> dict:
    """Mean of the per-scene differences ``a[s] - b[s]`` over the scenes both have, with an interval.

    Scenes are paired by name; a scene missing from either side, or whose value is None / NaN /
    infinite on either side, is left out. Scenes are taken in sorted name order, so the result
    does not depend on dict order (the bootstrap included).

    Args:
        a: scene name -> metric value of the first condition.
        b: scene name -> metric value of the second condition.
        method: ``"t"`` (Student t interval of the mean, n - 1 degrees of freedom) or
            ``"bootstrap"`` (percentile interval of the mean over
            :data:`BOOTSTRAP_RESAMPLES` resamples of the scenes with replacement).
        confidence: coverage of the interval, in (0, 1).
        seed: seed of the bootstrap resampling.

    Returns:
        ``{"n", "mean", "ci95": [lo, hi] or None, "method", "confidence", "per_scene"}``: the
        number of paired scenes, the mean difference, its two-sided interval at ``confidence``
        (None when n = 1; the key keeps its name at other confidences), the method, the
        confidence and ``scene -> a - b`` in sorted scene order.

    Raises:
        ValidationError: unknown ``method``, ``confidence`` outside (0, 1), or no scene paired.
    """
    if method not in METHODS:
        raise ValidationError("method", method, f"one of {', '.join(METHODS)}")
    if not _finite(confidence) or not 0.0 < float(confidence) < 1.0:
        raise ValidationError("confidence", confidence, "a number strictly between 0 and 1")
    scenes = sorted(s for s in set(a) & set(b) if _finite(a[s]) and _finite(b[s]))
    if not scenes:
        raise ValidationError(
            "a, b",
            f"{len(a)} and {len(b)} scenes, none with a finite value in both",
            "at least one scene with a finite value in both conditions",
        )
    d = np.array([float(a[s]) - float(b[s]) for s in scenes], dtype=np.float64)
    n, mean = len(d), float(d.mean())
    ci: list[float] | None = None
    if n > 1 and method == "t":
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * float(d.std(ddof=1)) / math.sqrt(n)
        ci = [mean - half, mean + half]
    elif n > 1:
        idx = np.random.default_rng(seed).integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))
        lo, hi = np.quantile(d[idx].mean(axis=1), [0.5 - confidence / 2, 0.5 + confidence / 2])
        ci = [float(lo), float(hi)]
    return {
        "n": n,
        "mean": mean,
        "ci95": ci,
        "method": method,
        "confidence": float(confidence),
        "per_scene": {s: float(v) for s, v in zip(scenes, d)},
    }
