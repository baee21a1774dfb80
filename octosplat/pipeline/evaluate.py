"""End-of-run evaluation against the scene's ground truth: reconstruction, novel views, phenotyping.

The scene evaluated against is ``Components.truth_scene``, decided once when the run was built
(``eval.enabled`` and the scene's :class:`~octosplat.core.interfaces.GroundTruthScene`
capability). Without one (a live robot, or ``eval.enabled: false``) the reconstruction,
phenotyping-accuracy and novel-view metrics are None, and the fruit clusters found are still
reported.
"""

from __future__ import annotations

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
    """

    metrics: dict[str, Any] = field(default_factory=dict)
    fruit_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    phenotyping: Any = None
    views: list[tuple[str, Any, Any, Any]] = field(default_factory=list)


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
