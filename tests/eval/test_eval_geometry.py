"""Chamfer distance, precision, recall and F1 on constructed clouds with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.eval.geometry import (
    chamfer_distance,
    nearest_distances,
    precision_recall_f1,
    reconstruction_metrics,
)

SPACING = 0.1


def _grid(n: int = 6) -> np.ndarray:
    """A cubic lattice with 0.1 m spacing, so a small shift keeps every point's twin nearest."""
    ax = np.arange(n) * SPACING
    return np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)


def test_identical_clouds() -> None:
    q = _grid()
    m = reconstruction_metrics(q.copy(), q)
    assert m.chamfer == 0.0 and m.precision == 1.0 and m.recall == 1.0 and m.f1 == 1.0
    assert m.num_pred == m.num_gt == len(q)


@pytest.mark.parametrize("shift, inside", [(0.004, True), (0.02, False)])
def test_uniform_shift_gives_known_cd_and_pr(shift: float, inside: bool) -> None:
    q = _grid()
    p = q + np.array([shift, 0.0, 0.0])
    m = reconstruction_metrics(p, q, threshold=0.01)
    assert m.chamfer == pytest.approx(2 * shift, abs=1e-12)  # sum of the two directed means
    assert m.mean_pred_to_gt == pytest.approx(shift) and m.mean_gt_to_pred == pytest.approx(shift)
    expected = 1.0 if inside else 0.0
    assert (m.precision, m.recall, m.f1) == (expected, expected, expected)


def test_mixed_shift_gives_half_precision_and_recall() -> None:
    q = _grid()
    shifts = np.where(np.arange(len(q)) % 2 == 0, 0.004, 0.02)
    p = q.copy()
    p[:, 2] += shifts
    m = reconstruction_metrics(p, q)
    assert m.precision == pytest.approx(0.5) and m.recall == pytest.approx(0.5) and m.f1 == pytest.approx(0.5)
    assert m.chamfer == pytest.approx(2 * shifts.mean())


def test_subset_reconstruction_is_precise_but_incomplete() -> None:
    q = _grid()
    keep = q[:, 0] < 0.25  # the three lowest x-layers of six
    m = reconstruction_metrics(q[keep], q)
    assert m.precision == 1.0 and m.recall == pytest.approx(0.5)
    assert m.f1 == pytest.approx(2 * 0.5 / 1.5)
    # missing layers sit 1, 2, 3 spacings from the kept ones
    assert m.mean_gt_to_pred == pytest.approx(np.mean([0, 0, 0, 1, 2, 3]) * SPACING)
    assert m.chamfer == pytest.approx(m.mean_gt_to_pred)


def test_matches_brute_force_on_random_clouds() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 0.1, size=(300, 3))
    q = rng.uniform(0, 0.1, size=(250, 3))
    d = np.linalg.norm(p[:, None] - q[None], axis=-1)
    m = reconstruction_metrics(p, q, threshold=0.01)
    assert m.chamfer == pytest.approx(d.min(1).mean() + d.min(0).mean(), rel=1e-12)
    assert m.precision == pytest.approx(np.mean(d.min(1) < 0.01))
    assert m.recall == pytest.approx(np.mean(d.min(0) < 0.01))
    assert np.allclose(nearest_distances(p, q), d.min(1))
    assert chamfer_distance(p, q) == pytest.approx(m.chamfer)
    assert precision_recall_f1(p, q, 0.01) == pytest.approx((m.precision, m.recall, m.f1))


@pytest.mark.parametrize("which", ["pred", "gt", "both"])
def test_empty_clouds_give_worst_values_not_nan(which: str) -> None:
    q = _grid(3)
    empty = np.zeros((0, 3))
    p, g = {"pred": (empty, q), "gt": (q, []), "both": ([], empty)}[which]
    m = reconstruction_metrics(p, g)
    assert m.chamfer == math.inf and (m.precision, m.recall, m.f1) == (0.0, 0.0, 0.0)
    assert not any(isinstance(v, float) and math.isnan(v) for v in m.as_dict().values() if v is not None)
    assert json.loads(json.dumps(m.as_dict()))["chamfer"] is None


def test_non_finite_rows_are_dropped_and_counted() -> None:
    q = _grid(3)
    p = np.vstack([q, [[np.nan, 0, 0], [np.inf, 1, 1]]])
    m = reconstruction_metrics(p, q)
    assert m.dropped_pred == 2 and m.num_pred == len(q) and m.chamfer == 0.0
    m2 = reconstruction_metrics(np.full((4, 3), np.nan), q)
    assert m2.num_pred == 0 and m2.dropped_pred == 4 and m2.f1 == 0.0


def test_bad_input_names_the_field() -> None:
    with pytest.raises(ValidationError, match="pred"):
        reconstruction_metrics(np.zeros((5, 2)), _grid(2))
    with pytest.raises(ValidationError, match="gt"):
        reconstruction_metrics(_grid(2), np.array([["a", "b", "c"]]))
    with pytest.raises(ValidationError, match="threshold"):
        reconstruction_metrics(_grid(2), _grid(2), threshold=0.0)
