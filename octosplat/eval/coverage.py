"""Viewpoints-to-coverage: how fast a run covers the fruit, from its running fruit recall.

After each mapped viewpoint the run's coverage is the fraction of the true fruit surface points
closer than ``eval.threshold`` (strictly, as for recall in :mod:`octosplat.eval.geometry`) to a
reconstructed fruit point: the end-of-run recall, measured as the run goes, so the last value of
the curve equals the run's ``recall``. Pure numpy/scipy: it runs nothing and reads no files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.eval.geometry import as_points, nearest_distances

COVERAGE_FRACTION = 0.8
"""Share of the final coverage :func:`viewpoints_to_coverage` waits for."""
COLUMN = "coverage"
"""The timings.csv column holding the curve."""

__all__ = ["COLUMN", "COVERAGE_FRACTION", "coverage_curve", "fruit_coverage", "viewpoints_to_coverage"]


def fruit_coverage(pred: np.ndarray, truth: np.ndarray, threshold: float) -> float:
    """Fraction of ``truth`` points closer than ``threshold`` to some ``pred`` point (recall).

    Args:
        pred: [N, 3] reconstructed fruit points, world frame, metres.
        truth: [M, 3] true fruit surface points, same frame.
        threshold: distance in metres (> 0).

    Returns:
        Coverage in [0, 1]; 0.0 when either cloud is empty (after dropping non-finite rows).

    Raises:
        ValidationError: on malformed clouds or a threshold that is not a positive number.
    """
    if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold > 0):
        raise ValidationError("eval.threshold", threshold, "a finite distance > 0 in metres")
    P, _ = as_points(pred, "pred")
    Q, _ = as_points(truth, "truth")
    if len(P) == 0 or len(Q) == 0:
        return 0.0
    return float(np.count_nonzero(nearest_distances(Q, P) < threshold)) / len(Q)


def viewpoints_to_coverage(curve: Sequence[float], fraction: float = COVERAGE_FRACTION) -> int | None:
    """The first viewpoint count at which the coverage curve reaches ``fraction`` of its final value.

    With ``curve[i]`` the coverage after ``i + 1`` mapped viewpoints, this is the smallest ``n``
    with ``curve[n - 1] >= fraction * curve[-1]`` (1-based; fewer is better). The reference is the
    run's own final coverage, so it measures how early a run gets most of what it ends with, not
    how much it gets (compare ``recall`` for that); a curve that dips and recovers counts its
    first crossing.

    Args:
        curve: coverage after each mapped viewpoint, in order, each in [0, 1].
        fraction: share of the final value to reach, in (0, 1].

    Returns:
        The viewpoint count, or None when the curve never gets there: empty, or a final value of
        0 (no fruit covered at all).

    Raises:
        ValidationError: naming ``fraction`` outside (0, 1], or ``coverage_curve`` when a value is
            not a finite number in [0, 1].
    """
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise ValidationError("fraction", fraction, "a share of the final coverage in (0, 1]")
    values = []
    for v in curve:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 1.0):
            raise ValidationError("coverage_curve", v, "coverage values in [0, 1]")
        values.append(float(v))
    if not values or values[-1] <= 0.0:
        return None
    goal = fraction * values[-1] - 1e-12  # the last value always reaches its own share
    return next(i + 1 for i, v in enumerate(values) if v >= goal)


def coverage_curve(rows: Sequence[Mapping[str, Any]]) -> list[float] | None:
    """The coverage curve of a run from its timings rows (the :data:`COLUMN` of each).

    Returns:
        One value per row, in order; None when there are no rows or a row has no coverage
        (a run without ``eval.coverage_curve``, a replay, or a scene without ground truth).
    """
    values = [r.get(COLUMN) for r in rows]
    if not values or any(v is None or v == "" for v in values):
        return None
    return [float(v) for v in values]
