"""Paired differences between two conditions: pairing, t and bootstrap intervals, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.eval.paired import paired_difference


def test_t_interval_matches_the_hand_computed_one() -> None:
    a = {"s1": 1.5, "s2": 3.0, "s3": 4.5}
    b = {"s1": 0.5, "s2": 1.0, "s3": 1.5}  # differences 1, 2, 3: mean 2, sd 1
    r = paired_difference(a, b)
    half = 4.302652729911275 / math.sqrt(3)  # t_{0.975, 2} * sd / sqrt(n)
    assert r["n"] == 3 and r["method"] == "t" and r["mean"] == pytest.approx(2.0)
    assert r["ci95"] == pytest.approx([2.0 - half, 2.0 + half])
    assert r["per_scene"] == pytest.approx({"s1": 1.0, "s2": 2.0, "s3": 3.0})


@pytest.mark.parametrize(
    ("df", "confidence", "quantile"),
    [(1, 0.95, 12.706204736174698), (4, 0.95, 2.7764451051977987), (9, 0.90, 1.8331129326536335)],
)
def test_t_interval_uses_the_t_quantile_of_n_minus_one(df: int, confidence: float, quantile: float) -> None:
    d = np.arange(df + 1, dtype=np.float64) ** 1.5
    a = {f"s{i}": v for i, v in enumerate(d)}
    r = paired_difference(a, dict.fromkeys(a, 0.0), confidence=confidence)
    half = quantile * d.std(ddof=1) / math.sqrt(df + 1)
    assert r["ci95"] == pytest.approx([d.mean() - half, d.mean() + half])
    assert r["confidence"] == confidence


def test_pairs_only_scenes_with_values_on_both_sides() -> None:
    a = {"row1": 0.9, "row2": 0.8, "row3": 0.7, "only_a": 0.1, "nan_b": 0.5}
    b = {"row3": 0.6, "row1": 0.85, "row2": float("nan"), "nan_b": None, "only_b": 0.3}
    r = paired_difference(a, b)
    assert r["n"] == 2 and list(r["per_scene"]) == ["row1", "row3"]
    assert r["mean"] == pytest.approx((0.05 + 0.1) / 2)


def test_one_scene_gives_the_mean_without_an_interval() -> None:
    for method in ("t", "bootstrap"):
        r = paired_difference({"s": 0.4}, {"s": 0.1, "other": 1.0}, method=method)
        assert r["n"] == 1 and r["mean"] == pytest.approx(0.3) and r["ci95"] is None


def test_bootstrap_interval_of_two_scenes_is_their_range() -> None:
    # resampled means of [0, 1] are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4: the 2.5% and
    # 97.5% percentiles are 0 and 1
    r = paired_difference({"a": 1.0, "b": 2.0}, {"a": 1.0, "b": 1.0}, method="bootstrap")
    assert r["method"] == "bootstrap" and r["ci95"] == pytest.approx([0.0, 1.0])


def test_bootstrap_is_seeded_and_close_to_t_on_normal_data() -> None:
    rng = np.random.default_rng(3)
    a = {f"s{i}": v for i, v in enumerate(rng.normal(0.5, 1.0, 40))}
    b = dict.fromkeys(a, 0.0)
    r1 = paired_difference(a, b, method="bootstrap", seed=7)
    r2 = paired_difference(dict(reversed(list(a.items()))), b, method="bootstrap", seed=7)
    assert r1 == r2  # same seed, any dict order -> same interval
    assert paired_difference(a, b, method="bootstrap", seed=8)["ci95"] != r1["ci95"]
    t = paired_difference(a, b)
    assert r1["ci95"][0] < r1["mean"] < r1["ci95"][1]
    width_b, width_t = np.diff(r1["ci95"])[0], np.diff(t["ci95"])[0]
    assert width_b == pytest.approx(width_t, rel=0.15)


def test_constant_differences_have_a_zero_width_interval() -> None:
    r = paired_difference({"a": 2.0, "b": 3.0, "c": 4.0}, {"a": 1.5, "b": 2.5, "c": 3.5})
    assert r["ci95"] == pytest.approx([0.5, 0.5])


def test_bad_input_is_named() -> None:
    with pytest.raises(ValidationError, match="a, b: .*expected at least one scene"):
        paired_difference({"a": 1.0}, {"b": 1.0})
    with pytest.raises(ValidationError, match="a, b"):
        paired_difference({}, {})
    with pytest.raises(ValidationError, match="method: got 'wilcoxon'"):
        paired_difference({"a": 1.0}, {"a": 1.0}, method="wilcoxon")
    with pytest.raises(ValidationError, match="confidence: got 95"):
        paired_difference({"a": 1.0}, {"a": 1.0}, confidence=95)
