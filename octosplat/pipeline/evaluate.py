"""End-of-run evaluation against the scene's ground truth: reconstruction, novel views, phenotyping.

The scene evaluated against is ``Components.truth_scene``, decided once when the run was built
(``eval.enabled`` and the scene's :class:`~octosplat.core.interfaces.GroundTruthScene`
capability). Without one (a live robot, or ``eval.enabled: false``) the reconstruction,
phenotyping-accuracy and novel-view metrics are None, and the fruit clusters found are still
reported.

A mission over rows is evaluated row by row (:func:`evaluate_rows`): each row's submap, loaded
back from the run folder one at a time, against that row's truth, and the totals over its rows.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from octosplat.core.types import SemanticClass
from octosplat.pipeline.build import Components

log = logging.getLogger(__name__)


@dataclass
class Evaluation:
    """Metrics and the artefacts they came from.

    Attributes:
        metrics: flat metric name -> value (None where not applicable).
        fruit_points: [N, 3] reconstructed fruit points, world frame, metres.
        phenotyping: the :class:`~octosplat.eval.phenotyping.PhenotypingResult`.
        views: ``(name, RenderOutput, reference Frame, ViewMetrics)`` per novel view.
        rows: a mission over rows: each row's evaluation, by row number (their ``views`` keep
            the first view's images only); empty otherwise.
        map_points: a mission over rows: [M, 3] a sample of every row's Gaussian centres (the
            report's map), else None.
        map_labels: [M] int64 the likeliest class of each of ``map_points``, or None.
    """

    metrics: dict[str, Any] = field(default_factory=dict)
    fruit_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    phenotyping: Any = None
    views: list[tuple[str, Any, Any, Any]] = field(default_factory=list)
    rows: dict[int, Evaluation] = field(default_factory=dict)
    map_points: np.ndarray | None = None
    map_labels: np.ndarray | None = None

    def fruit_table(self) -> list[dict[str, Any]]:
        """The ``fruits.csv`` rows: one per fruit found; of a mission over rows with the crop
        ``row`` first (fruit ids count per row)."""
        if not self.rows:
            return self.phenotyping.rows()
        return [{"row": r, **f} for r, ev in self.rows.items() for f in ev.phenotyping.rows()]


def fruit_points(c: Components) -> np.ndarray:
    """Reconstructed fruit points: centres of the Gaussians the backbone's class rule calls fruit,
    or fruit voxels without splats."""
    if c.backbone is None:
        return np.asarray(c.occupancy.occupied_points(label=int(SemanticClass.FRUIT)), dtype=np.float64)
    if c.backbone.num_gaussians == 0:
        return np.zeros((0, 3))
    return np.asarray(c.backbone.points(int(SemanticClass.FRUIT)), dtype=np.float64).reshape(-1, 3)


def evaluate(config: Any, c: Components) -> Evaluation:
    """Evaluate the maps of a finished run (``config.eval`` says how, ``c.truth_scene`` against
    what)."""
    from octosplat.eval.geometry import reconstruction_metrics
    from octosplat.eval.phenotyping import phenotype, phenotyping_accuracy

    cfg = config.eval
    ev = Evaluation()
    ev.fruit_points = fruit_points(c)
    m = ev.metrics
    truth = c.truth_scene.ground_truth() if c.truth_scene is not None else None
    if truth is not None:
        rec = reconstruction_metrics(ev.fruit_points, np.asarray(truth.points), cfg.threshold)
        d = rec.as_dict()
        m.update(
            {"chamfer_m": d["chamfer"], "precision": d["precision"], "recall": d["recall"], "f1": d["f1"]}
        )
        m["num_fruit_points"] = int(rec.num_pred)
    else:
        m.update({"chamfer_m": None, "precision": None, "recall": None, "f1": None})
    ev.phenotyping = phenotype(ev.fruit_points, cfg.phenotyping)
    if truth is not None:
        acc = phenotyping_accuracy(ev.phenotyping, list(np.asarray(truth.volumes)))
        m.update({"count_accuracy": acc["count_accuracy"], "volume_accuracy": acc["volume_accuracy"]})
        m["gt_fruit_count"] = int(truth.count)
    else:
        m.update({"count_accuracy": None, "volume_accuracy": None})
    m["fruit_count"] = int(ev.phenotyping.count)
    m.update(_novel_views(config, c, ev))
    m["num_gaussians"] = int(c.backbone.num_gaussians) if c.backbone is not None else 0
    return ev


def _novel_views(config: Any, c: Components, ev: Evaluation) -> dict[str, Any]:
    out: dict[str, Any] = {"psnr": None, "ssim": None, "depth_l1_m": None, "miou": None}
    n = config.eval.novel_views
    scene = c.truth_scene
    if scene is None or n == 0 or c.backbone is None:
        return out
    from octosplat.eval.views import aggregate_view_metrics, view_metrics

    scored = []
    for i, T in enumerate(scene.novel_view_poses(n, seed=config.mission.seed)):
        reference = scene.observe_exact(c.intrinsics, T)
        render = c.backbone.render(c.intrinsics, T)
        vm = view_metrics(render, reference, config.eval.views)
        scored.append(vm)
        ev.views.append((f"view {i}", render, reference, vm))
    means = aggregate_view_metrics(scored).means()
    out.update(
        {
            "psnr": means.get("psnr"),
            "ssim": means.get("ssim"),
            "depth_l1_m": means.get("depth_l1"),
            "miou": means.get("miou"),
        }
    )
    return out


MAP_SAMPLE = 200_000
"""Gaussian centres a report's map shows at most (over all rows)."""


def evaluate_rows(config: Any, c: Components, rows: Any, submaps: Any) -> Evaluation:
    """Evaluate a finished mission over rows, one row's submap in memory at a time.

    Each row's backbone is loaded back from the run folder into a fresh backbone and evaluated
    by :func:`evaluate` against that row's scene (its truth and novel views). The totals are the
    same metrics over all rows: reconstruction against every mapped row's fruit points, counts and
    volumes summed, novel-view metrics over every row's views, Gaussians summed.

    Args:
        config: the run's config.
        c: the run's components.
        rows: the mission's :class:`~octosplat.pipeline.rows.MissionRows`.
        submaps: the :class:`~octosplat.pipeline.rows.RowSubmaps` holding every row's submap.
    """
    from octosplat.eval.views import aggregate_view_metrics
    from octosplat.pipeline.loop import gaussian_class_probs
    from octosplat.pipeline.rows import fresh_backbone

    total = Evaluation()
    per_view, samples, labels = [], [], []
    per_row_sample = MAP_SAMPLE // max(1, len(rows.rows))
    for row in rows.rows:
        backbone = submaps.load(row, fresh_backbone(config, c))
        scene = rows.scenes[row] if c.truth_scene is not None else None
        ev = evaluate(config, dataclasses.replace(c, backbone=backbone, truth_scene=scene))
        per_view += [vm for _, _, _, vm in ev.views]
        ev.views = ev.views[:1]  # the report shows one view per row; the rest are scored
        if backbone.num_gaussians:
            keep = np.random.default_rng(row).permutation(backbone.num_gaussians)[:per_row_sample]
            samples.append(np.asarray(backbone.points(), dtype=np.float64)[keep])
            labels.append(gaussian_class_probs(backbone).argmax(axis=1)[keep])
        total.rows[row] = ev
        del backbone
        gc.collect()
    total.fruit_points = np.concatenate([ev.fruit_points for ev in total.rows.values()]).reshape(-1, 3)
    total.phenotyping = _joined_phenotyping([ev.phenotyping for ev in total.rows.values()])
    total.views = [(f"row {r}: {name}", *rest) for r, ev in total.rows.items() for name, *rest in ev.views]
    total.map_points = np.concatenate(samples) if samples else np.zeros((0, 3))
    total.map_labels = np.concatenate(labels).astype(np.int64) if labels else np.zeros(0, np.int64)
    m = total.metrics
    truths = [rows.scenes[r].ground_truth() for r in rows.rows] if c.truth_scene is not None else None
    m.update(_total_fruit_metrics(config, total, truths))
    means = aggregate_view_metrics(per_view).means() if per_view else {}
    m.update({"psnr": means.get("psnr"), "ssim": means.get("ssim")})
    m.update({"depth_l1_m": means.get("depth_l1"), "miou": means.get("miou")})
    m["num_gaussians"] = sum(int(ev.metrics["num_gaussians"]) for ev in total.rows.values())
    return total


def _total_fruit_metrics(config: Any, total: Evaluation, truths: list | None) -> dict[str, Any]:
    """Reconstruction and phenotyping metrics over every row (None without ground truth)."""
    from octosplat.eval.geometry import reconstruction_metrics
    from octosplat.eval.phenotyping import accuracy

    m: dict[str, Any] = {"chamfer_m": None, "precision": None, "recall": None, "f1": None}
    m.update({"count_accuracy": None, "volume_accuracy": None})
    if truths is not None:
        points = np.concatenate([np.asarray(t.points) for t in truths]).reshape(-1, 3)
        rec = reconstruction_metrics(total.fruit_points, points, config.eval.threshold)
        d = rec.as_dict()
        m.update({"chamfer_m": d["chamfer"], "precision": d["precision"], "recall": d["recall"]})
        m["f1"] = d["f1"]
        m["num_fruit_points"] = int(rec.num_pred)
        gt_count = sum(int(t.count) for t in truths)
        gt_volume = float(sum(float(np.sum(t.volumes)) for t in truths))
        m["count_accuracy"] = accuracy(float(gt_count), float(total.phenotyping.count))
        m["volume_accuracy"] = accuracy(gt_volume, total.phenotyping.total_volume)
        m["gt_fruit_count"] = gt_count
    m["fruit_count"] = int(total.phenotyping.count)
    return m


def _joined_phenotyping(parts: list[Any]) -> Any:
    """One :class:`~octosplat.eval.phenotyping.PhenotypingResult` of every row's fruits (ids as
    each row numbers them; ``labels`` concatenated in row order)."""
    from octosplat.eval.phenotyping import PhenotypingResult

    return PhenotypingResult(
        fruits=[f for p in parts for f in p.fruits],
        labels=np.concatenate([p.labels for p in parts]) if parts else np.zeros(0, np.int64),
        removed_by_denoise=sum(p.removed_by_denoise for p in parts),
        noise_points=sum(p.noise_points for p in parts),
        nonfinite_points=sum(p.nonfinite_points for p in parts),
        degenerate_hulls=sum(p.degenerate_hulls for p in parts),
    )
