"""The bench's paired comparisons: per-scene differences between two experiments, with intervals.

Each :class:`Comparison` names two experiments (``name@condition``) and a metric; its value per
scene is a difference ``a - b``, or a reduction ``1 - a / b``, and the mean over scenes comes with
a 95% Student t interval (:func:`octosplat.eval.paired.paired_difference`). A target is judged on
the mean (``on="mean"``) or on the interval's lower / upper end (``on="lower"`` / ``"upper"``), so
"above zero with the interval above zero" is ``(">", 0.0, "lower")``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from octosplat.eval.paired import paired_difference

COMBINED = "seg/depth"


@dataclass(frozen=True)
class Comparison:
    """One paired comparison of the bench.

    Attributes:
        name: what it measures, as the report shows it.
        metric: a metrics.json key, or ``seconds_per_viewpoint.<phase>``.
        a: ``name@condition`` of the first experiment.
        b: ``name@condition`` of the second.
        kind: ``difference`` (a - b) or ``reduction`` (1 - a / b).
        target: ``(op, value, on)`` with op in ``>=, >, <=, <`` and on in ``mean, lower, upper``,
            or None (reported only).
    """

    name: str
    metric: str
    a: str
    b: str
    kind: str = "difference"
    target: tuple[str, float, str] | None = None


FIXED_COMPARISONS: tuple[Comparison, ...] = (
    Comparison(
        "seg noise: seg/none - none/none", "f1", "sgs_ours@seg/none", "sgs_ours@none/none",
        target=(">=", -0.03, "mean"),
    ),
    Comparison(
        "both noises: seg/depth - none/none", "f1", "sgs_ours@seg/depth", "sgs_ours@none/none",
        target=(">=", -0.05, "mean"),
    ),
    Comparison("depth noise: none/depth - none/none", "f1", "sgs_ours@none/depth", "sgs_ours@none/none"),
    Comparison(
        "evidence-scaled semantic steps - plain Adam (seg/none)", "f1", "sgs_ours@seg/none",
        "sgs_ours_adam@seg/none",
    ),
    Comparison(
        "evidence-scaled semantic steps - plain Adam (seg/none)", "precision", "sgs_ours@seg/none",
        "sgs_ours_adam@seg/none",
    ),
    Comparison(
        "ours - vanilla", "f1", f"sgs_ours@{COMBINED}", f"sgs@{COMBINED}", target=(">", 0.0, "lower")
    ),
    Comparison(
        "ours - robust mapping", "f1", f"sgs_ours@{COMBINED}", f"sgs_rm@{COMBINED}",
        target=(">", 0.0, "lower"),
    ),
    Comparison(
        "robust mapping - vanilla", "f1", f"sgs_rm@{COMBINED}", f"sgs@{COMBINED}",
        target=(">", 0.0, "lower"),
    ),
    Comparison(
        "background pruning alone - vanilla", "precision", f"sgs_bp@{COMBINED}", f"sgs@{COMBINED}"
    ),
    Comparison(
        "ours - vanilla", "chamfer_m", f"sgs_ours@{COMBINED}", f"sgs@{COMBINED}", target=("<", 0.0, "upper")
    ),
    Comparison(
        "Gaussians removed by pruning (ours vs vanilla)", "num_gaussians", f"sgs_ours@{COMBINED}",
        f"sgs@{COMBINED}", kind="reduction", target=(">=", 0.69, "mean"),
    ),
    Comparison(
        "Gaussians removed by pruning (ours vs robust mapping)", "num_gaussians",
        f"sgs_ours@{COMBINED}", f"sgs_rm@{COMBINED}", kind="reduction",
    ),
    Comparison(
        "splat mapping time saved (ours vs vanilla)", "seconds_per_viewpoint.splat_mapping",
        f"sgs_ours@{COMBINED}", f"sgs@{COMBINED}", kind="reduction", target=(">=", 0.40, "mean"),
    ),
    Comparison(
        "pruning keeps F1: ours - robust mapping", "recall", f"sgs_ours@{COMBINED}", f"sgs_rm@{COMBINED}"
    ),
    Comparison(
        "ours - 0.01 m occupancy (combined noise)", "f1", f"sgs_ours@{COMBINED}",
        f"octomap_0.01m@{COMBINED}",
    ),
)  # fmt: skip
"""The fixed protocol's comparisons, with the method's targets."""

ACTIVE_COMPARISONS: tuple[Comparison, ...] = (
    Comparison("planner: graph - greedy", "f1", f"hybrid@{COMBINED}", f"hybrid_greedy@{COMBINED}"),
    Comparison(
        "planner: graph - greedy, viewpoints to 80% coverage (lower is better)", "viewpoints_to_coverage",
        f"hybrid@{COMBINED}", f"hybrid_greedy@{COMBINED}",
    ),
)  # fmt: skip
"""The active protocol's comparisons: the graph planner against the greedy next-best view on the
same scenes under combined noise (reported, no targets)."""


def metric_value(metrics: dict[str, Any], metric: str) -> float | None:
    """``metrics[metric]``, following one ``a.b`` level; None when absent or not a number."""
    value: Any = metrics
    for part in metric.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def per_scene(runs: list[dict], key: str, metric: str) -> dict[str, float]:
    """scene -> value of ``metric`` for experiment ``key`` (``name@condition``) in bench ``runs``."""
    name, cond = key.split("@", 1)
    out = {}
    for r in runs:
        if r["experiment"] == name and r["condition"] == cond:
            v = metric_value(r["metrics"], metric)
            if v is not None:
                out[f"row{r['row']}_rep{r['replica']}"] = v
    return out


def _met(target: tuple[str, float, str] | None, mean: float, ci: list[float] | None) -> bool | None:
    if target is None:
        return None
    op, value, on = target
    x = mean if on == "mean" else None if ci is None else ci[0] if on == "lower" else ci[1]
    if x is None:
        return None
    return {">=": x >= value, ">": x > value, "<=": x <= value, "<": x < value}[op]


def paired_results(runs: list[dict], comparisons: tuple[Comparison, ...] = FIXED_COMPARISONS) -> list[dict]:
    """Each comparison over the scenes where both experiments finished (skipped where none did)."""
    out = []
    for c in comparisons:
        a, b = per_scene(runs, c.a, c.metric), per_scene(runs, c.b, c.metric)
        if c.kind == "reduction":
            a = {s: 1.0 - v / b[s] for s, v in a.items() if s in b and b[s]}
            b = {s: 0.0 for s in a}
        scenes = set(a) & set(b)
        if not scenes:
            continue
        d = paired_difference({s: a[s] for s in scenes}, {s: b[s] for s in scenes}, method="t")
        out.append(
            {
                "name": c.name,
                "metric": c.metric if c.kind == "difference" else f"{c.metric} (1 - a/b)",
                "a": c.a,
                "b": c.b,
                "n": d["n"],
                "mean": d["mean"],
                "ci95": d["ci95"],
                "method": d["method"],
                "per_scene": d["per_scene"],
                "target": None
                if c.target is None
                else {"op": c.target[0], "value": c.target[1], "on": c.target[2]},
                "met": _met(c.target, d["mean"], d["ci95"]),
            }
        )
    return out


REPRODUCED_SECTIONS = ("backbone", "segmenter", "occupancy", "camera")
"""Config sections that must match for a replay to reproduce its recording's live run."""


def _sections(runs: list[dict], key: str) -> dict[str, dict | None]:
    name, cond = key.split("@", 1)
    out = {}
    for r in runs:
        if r["experiment"] == name and r["condition"] == cond:
            out[f"row{r['row']}_rep{r['replica']}"] = (r["metrics"].get("provenance") or {}).get(
                "section_hashes"
            )
    return out


def reproduction(runs: list[dict]) -> dict[str, float | None]:
    """scene -> |F1 of the live recording run - F1 of its replay| (``hybrid`` against
    ``sgs_ours`` under combined noise): how exactly the replay reproduces the live run. None for
    a scene whose replay maps with another backbone, segmenter, occupancy or camera config than
    the recording ran with (a recording made with earlier defaults), where no match is expected."""
    live = per_scene(runs, f"hybrid@{COMBINED}", "f1")
    replay = per_scene(runs, f"sgs_ours@{COMBINED}", "f1")
    live_cfg, replay_cfg = _sections(runs, f"hybrid@{COMBINED}"), _sections(runs, f"sgs_ours@{COMBINED}")
    out: dict[str, float | None] = {}
    for s in sorted(set(live) & set(replay)):
        a, b = live_cfg.get(s), replay_cfg.get(s)
        same = a is not None and b is not None and all(a.get(k) == b.get(k) for k in REPRODUCED_SECTIONS)
        out[s] = abs(live[s] - replay[s]) if same else None
    return out
