"""The bench's report.md: the paper's tables with our numbers beside them, targets, figures.

Optional parts of bench.json are rendered when present: ``provenance`` (a key/value table at the
top) and ``paired`` (paired differences: a table and a forest plot, ``figures/paired.png``).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from octosplat.eval.comparison_figures import forest_plot, grouped_bar_figure
from octosplat.eval.figures import figure_to_image
from octosplat.eval.report import save_png
from octosplat.io.atomic import write_text
from octosplat.pipeline.bench import RECON, VIEWS

PAPER_NAMES = {
    "octomap_0.01m": "semantic_octomap_0.01m",
    "sgs": "sgs",
    "sgs_ours": "sgs_ours",
    "surfel2d": "surfel2d",
    "surfel2d_ours": "surfel2d_ours",
    "gs3lam": "gs3lam",
    "gs3lam_ours": "gs3lam_ours",
}


LOOP_TIME_TARGET = 1.0
"""Most the hybrid loop may take per viewpoint, as a multiple of the 0.01 m OctoMap loop's
(``octomap_plugin_0.01m``: OctoMap itself); the 0.01 m loop on semantic_voxels is reported beside."""


def paper_tables() -> dict:
    """The paper's tables (mean, std) as shipped in ``octosplat/data/paper_tables.json``."""
    return json.loads(resources.files("octosplat.data").joinpath("paper_tables.json").read_text())


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, (list, tuple)) and len(v) == 2:
        return f"{v[0]:.{digits}f} ± {v[1]:.{digits}f}"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _table(rows: list[list[str]], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _metric_rows(agg: dict, paper: dict, names: list[str], metrics: tuple[str, ...]) -> list[list[str]]:
    rows = []
    for name in names:
        ours = agg.get(name)
        if ours is None:
            continue
        ref = paper.get(PAPER_NAMES.get(name, name), {})
        rows.append([name] + [f"{_fmt(ours.get(m))} ({_fmt(ref.get(m))})" for m in metrics])
    return rows


def _mean(agg: dict, name: str, metric: str) -> float | None:
    v = agg.get(name, {}).get(metric)
    return None if v is None else float(v[0])


def _spv(agg: dict, name: str, phase: str) -> float | None:
    v = agg.get(name, {}).get("seconds_per_viewpoint", {}).get(phase)
    return None if v is None else float(v[0])


def targets(data: dict) -> list[tuple[str, bool | None, str]]:
    """The method's targets on the embedded benchmark: (claim, met, our numbers)."""
    comb = data["aggregate"].get("seg/depth", {})
    out: list[tuple[str, bool | None, str]] = []

    def check(claim: str, value: bool | None, detail: str) -> None:
        out.append((claim, value, detail))

    f1o, f1b = _mean(comb, "sgs_ours", "f1"), _mean(comb, "octomap_0.01m", "f1")
    check("SGS with both mixins: F1 >= 0.90", None if f1o is None else f1o >= 0.90, f"F1 {_fmt(f1o)}")
    ratio = None if f1o is None or not f1b else f1o / f1b
    check(
        "... and >= 1.8x the 0.01 m semantic-occupancy baseline",
        None if ratio is None else ratio >= 1.8,
        f"{_fmt(ratio, 2)}x (baseline F1 {_fmt(f1b)})",
    )
    for b in data.get("backbones", []):
        fv, fo = _mean(comb, b, "f1"), _mean(comb, f"{b}_ours", "f1")
        cv, co = _mean(comb, b, "chamfer_m"), _mean(comb, f"{b}_ours", "chamfer_m")
        ok = None if None in (fv, fo, cv, co) else (fo > fv and co < cv)
        check(
            f"{b}: both mixins beat vanilla on F1 and Chamfer",
            ok,
            f"F1 {_fmt(fv)} -> {_fmt(fo)}, CD {_fmt(cv)} -> {_fmt(co)} m",
        )
    fv, frm, fbp, fboth = (_mean(comb, n, "f1") for n in ("sgs", "sgs_rm", "sgs_bp", "sgs_ours"))
    rv, rbp = _mean(comb, "sgs", "recall"), _mean(comb, "sgs_bp", "recall")
    ok = None if None in (fv, frm, fboth) else (fboth > frm > fv)
    check(
        "ablation order: both > robust mapping > vanilla (F1)",
        ok,
        f"{_fmt(fboth)} / {_fmt(frm)} / {_fmt(fv)}",
    )
    check(
        "pruning alone loses recall",
        None if None in (rv, rbp) else rbp < rv,
        f"recall {_fmt(rv)} -> {_fmt(rbp)}",
    )
    del fbp
    gv, go = _mean(comb, "sgs", "num_gaussians"), _mean(comb, "sgs_ours", "num_gaussians")
    red = None if not gv or go is None else 1 - go / gv
    check("pruning removes >= 69% of Gaussians", None if red is None else red >= 0.69, f"{_fmt(red, 2)}")
    tv, to = _spv(comb, "sgs", "splat_mapping"), _spv(comb, "sgs_ours", "splat_mapping")
    tred = None if not tv or to is None else 1 - to / tv
    check(
        "... and >= 40% of splat-mapping time",
        None if tred is None else tred >= 0.40,
        f"{_fmt(tv, 2)} -> {_fmt(to, 2)} s/vp ({_fmt(tred, 2)})",
    )
    th, tom = _spv(comb, "hybrid", "total"), _spv(comb, "octomap_plugin_0.01m", "total")
    ts = _spv(comb, "octomap_0.01m", "total")
    rel = None if th is None or not tom else th / tom
    beside = "-" if th is None or not ts else f"{_fmt(ts, 2)} s/vp ({_fmt(th / ts, 2)}x)"
    check(
        f"hybrid loop <= {LOOP_TIME_TARGET:.1f}x the 0.01 m OctoMap loop's time per viewpoint",
        None if rel is None else rel <= LOOP_TIME_TARGET,
        f"{_fmt(th, 2)} vs {_fmt(tom, 2)} s/vp ({_fmt(rel, 2)}x); semantic_voxels 0.01 m: {beside}",
    )
    ca, va = _mean(comb, "hybrid", "count_accuracy"), _mean(comb, "hybrid", "volume_accuracy")
    check("fruit count accuracy >= 80%", None if ca is None else ca >= 0.8, _fmt(ca))
    check("fruit volume accuracy >= 80%", None if va is None else va >= 0.8, _fmt(va))
    return out


CONDITION_ORDER = ("none/none", "none/depth", "seg/none", "seg/depth")
"""The robustness study's noise conditions (segmentation / depth), in the order shown."""


def f1_figure(data: dict, path: Path) -> Path:
    """Grouped bars: F1 (mean, std over scenes) per noise condition, baseline beside the hybrid loop."""
    series = {"octomap_0.01m": "#7a7a7a", "hybrid": "#d83a3a"}
    means, stds = {}, {}
    for name in series:
        vals = [data["aggregate"].get(cond, {}).get(name, {}).get("f1") for cond in CONDITION_ORDER]
        means[name] = [None if v is None else float(v[0]) for v in vals]
        stds[name] = [None if v is None else float(v[1]) for v in vals]
    fig = grouped_bar_figure(
        CONDITION_ORDER,
        means,
        errors=stds,
        colors=series,
        ylabel="F1 (mean \u00b1 std over scenes)",
        xlabel="condition: segmentation noise / depth noise",
        title="Reconstruction F1 under noise",
        ylim=(0.0, 1.05),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(figure_to_image(fig), path)


def paired_figure(paired: list[dict], path: Path) -> Path:
    """Forest plot of the paired differences (mean, interval, per-scene values, target)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(forest_plot(paired, title="Paired differences a \u2212 b over common scenes"), path)


_OPS = {">=": "\u2265", ">": ">", "<=": "\u2264", "<": "<", "==": "="}
_ON = {"mean": "mean", "lower": "lower bound", "upper": "upper bound"}
"""What a target is judged on (``target["on"]``, optional): the mean or an end of the interval."""


def _num(v: Any) -> str:
    return "-" if v is None else f"{float(v):.3g}"


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (dict, list)):
        v = json.dumps(v, sort_keys=True)
    return "-" if v is None else str(v).replace("|", "\\|").replace("\n", " ")


def provenance_section(prov: dict) -> str:
    """A key/value table of where the numbers came from (commit, machine, versions)."""
    return "## Provenance\n\n" + _table([[_cell(k), _cell(v)] for k, v in prov.items()], ["item", "value"])


def paired_section(paired: list[dict]) -> str:
    """The paired-differences table (one row per comparison); the figure is linked below it."""
    rows = []
    for p in paired:
        ci = p.get("ci95")
        t = p.get("target")
        target = "-" if not t else f"{_OPS.get(t.get('op'), t.get('op'))} {_num(t.get('value'))}"
        if t and t.get("on") in _ON:
            target += f" ({_ON[t['on']]})"
        rows.append(
            [
                _cell(p.get("name")),
                _cell(p.get("metric")),
                _cell(p.get("n")),
                _num(p.get("mean")),
                "-" if not ci or None in ci else f"[{_num(ci[0])}, {_num(ci[1])}]",
                _cell(p.get("method")),
                target,
                {True: "met", False: "not met"}.get(p.get("met"), "-"),
            ]
        )
    header = ["name", "metric", "n", "mean", "95% interval", "method", "target", "met"]
    return (
        "## Paired differences\n\n"
        "Differences a \u2212 b of one metric between two conditions on the scenes both finished; "
        "intervals are two-sided 95%.\n\n" + _table(rows, header)
    )


def write_bench_report(root: Path, data: dict) -> Path:
    """Write ``root/report.md`` (+ figures/f1_noise.png, figures/paired.png) from bench.json data."""
    paper = paper_tables()
    agg = data["aggregate"]
    comb = agg.get("seg/depth", {})
    scenes = ", ".join(f"row {s['row']} rep {s['replica']}" for s in data["scenes"])
    md = ["# OctoSplat bench\n"]
    if data.get("provenance"):
        md.append(provenance_section(data["provenance"]))
    md += [
        f"Scenes: {scenes}. Values are mean ± std over scenes; the paper's "
        "numbers (30 Gazebo scenes, Jetson AGX Orin) are in parentheses.\n",
    ]
    backbones = data.get("backbones", [])
    names = ["octomap_0.01m"] + [n for b in backbones for n in (b, f"{b}_ours")]
    md.append("## Reconstruction, combined noise\n")
    md.append(
        _table(_metric_rows(comb, paper["reconstruction_combined_noise"], names, RECON), ["method", *RECON])
    )
    md.append("\n## Novel views, combined noise (fruit-masked)\n")
    md.append(
        _table(
            _metric_rows(
                comb,
                paper["novel_views_combined_noise"]["simulation"],
                [n for n in names if n != "octomap_0.01m"],
                VIEWS,
            ),
            ["method", *VIEWS],
        )
    )
    md.append("\n## Robustness: F1 per condition (segmentation / depth noise)\n")
    rob = paper["robustness"]
    rows = []
    for name, pname in (("octomap_0.01m", "semantic_octomap_0.01m"), ("hybrid", "sgs_ours")):
        cells = []
        for cond in CONDITION_ORDER:
            ref = rob.get(pname, {}).get(cond, {}).get("f1")
            cells.append(f"{_fmt(_mean(agg.get(cond, {}), name, 'f1'))} ({_fmt(ref)})")
        rows.append([name, *cells])
    md.append(_table(rows, ["method", "none/none", "none/depth", "seg/none", "seg/depth"]))
    md.append("\n![F1 across noise](figures/f1_noise.png)\n")
    f1_figure(data, root / "figures" / "f1_noise.png")
    md.append("\n## Ablation (SGS, combined noise)\n")
    abl = paper["ablation_sgs_combined_noise"]
    rows = []
    for name, pname in (
        ("sgs", "vanilla"),
        ("sgs_rm", "robust_mapping"),
        ("sgs_bp", "background_pruning"),
        ("sgs_ours", "both"),
    ):
        if name in comb:
            rows.append(
                [pname] + [f"{_fmt(comb[name].get(m))} ({_fmt(abl[pname].get(m))})" for m in RECON + VIEWS]
            )
    md.append(_table(rows, ["variant", *RECON, *VIEWS]))
    md.append("\n## Runtime and memory with and without pruning (offline mapping of the recording)\n")
    mem = paper["memory_runtime_combined_noise"]
    rows = []
    for n in [x for b in backbones for x in (b, f"{b}_ours")]:
        if n not in comb:
            continue
        p = mem.get(PAPER_NAMES.get(n, n), {})
        rows.append(
            [
                n,
                f"{_fmt(comb[n].get('num_gaussians'), 0)} ({_fmt(p.get('num_gaussians_millions'), 2)} M)",
                f"{_fmt(comb[n].get('peak_memory_mb'), 0)} MB RSS "
                f"({_fmt(p.get('gpu_peak_memory_gb'), 2)} GB GPU)",
                f"{_fmt(comb[n].get('seconds_per_viewpoint', {}).get('splat_mapping'), 2)} "
                f"({_fmt(p.get('seconds_per_viewpoint'), 2)})",
            ]
        )
    md.append(_table(rows, ["method", "Gaussians", "peak memory", "splat mapping s/vp"]))
    md.append("\n## Full-loop runtime per viewpoint (combined noise)\n")
    rows = []
    for n in ("hybrid", "octomap_plugin_0.01m", "octomap_0.01m", "octomap_0.015m"):
        if n in comb:
            spv = comb[n].get("seconds_per_viewpoint", {})
            rows.append(
                [n]
                + [
                    _fmt(spv.get(p), 2)
                    for p in (
                        "occupancy_mapping",
                        "splat_mapping",
                        "mapping",
                        "planning",
                        "execution",
                        "total",
                    )
                ]
            )
    md.append(
        _table(
            rows, ["method", "occupancy", "splats", "mapping (parallel)", "planning", "execution", "total"]
        )
    )
    md.append(
        "\noctomap_plugin_0.01m: the 0.01 m semantic OctoMap on OctoMap itself (the paper's baseline); "
        "octomap_0.01m and octomap_0.015m: the same loop on our semantic_voxels kernel.\n"
    )
    md.append(f"\nPaper: {paper['full_loop_runtime']['_note']}.\n")
    md.append("\n## Phenotyping per row (hybrid, combined noise)\n")
    ph = paper["phenotyping_sgs_ours"]
    rows = []
    for run in data["runs"]:
        if run["experiment"] == "hybrid" and run["condition"] == "seg/depth":
            m, row = run["metrics"], run["row"]
            key = "row1_calibration" if row == 1 else f"row{row}"
            ref = ph.get(key, {})
            rows.append(
                [
                    f"row {row} rep {run['replica']}",
                    _fmt(m.get("count_accuracy")),
                    _fmt(m.get("volume_accuracy")),
                    f"{_fmt(ref.get('count'), 1)} / {_fmt(ref.get('volume'), 1)} %",
                ]
            )
    md.append(_table(rows, ["scene", "count accuracy", "volume accuracy", "paper count / volume"]))
    if data.get("paired"):
        md.append("\n" + paired_section(data["paired"]))
        paired_figure(data["paired"], root / "figures" / "paired.png")
        md.append("\n![paired differences](figures/paired.png)\n")
    md.append("\n## Targets\n")
    rows = [
        [claim, {True: "met", False: "not met", None: "not measured"}[ok], detail]
        for claim, ok, detail in targets(data)
    ]
    md.append(_table(rows, ["target", "result", "ours"]))
    path = root / "report.md"
    write_text(path, "\n".join(md))
    return path
