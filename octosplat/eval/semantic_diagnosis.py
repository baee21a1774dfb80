"""Where a semantic Gaussian map goes wrong: false fruit and missed fruit, explained per Gaussian.

Given a mapped backbone, its keyframes and the scene's true fruit points, it splits the error of
the fruit reconstruction into its causes: false fruit by how strongly the Gaussian's semantics
say fruit, by the label of the pixel it was born from, and by how often (and how confidently)
the keyframes labelled it fruit; missed fruit into "no Gaussian there" (geometry lost or never
made) and "a Gaussian there, not called fruit" (semantics). Reads only; changes nothing.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from octosplat.core.types import SemanticClass

FRUIT = int(SemanticClass.FRUIT)
P_BINS = (0.0, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.01)


def keyframe_votes(backbone: Any, points: np.ndarray, depth_tolerance: float = 0.02) -> dict[str, np.ndarray]:
    """Per point, what the keyframes saw there: ``views`` (keyframes whose valid depth at the
    projected pixel lies within ``depth_tolerance`` metres of the point), ``fruit_views`` (those
    labelled fruit) and ``fruit_weight`` / ``weight`` (the same, summed confidence squared).

    Args:
        backbone: a :class:`~octosplat.splat.backbone.GaussianBackbone` (its ``keyframes``).
        points: [N, 3] world points, metres.
    """
    n = len(points)
    views, fruit_views = np.zeros(n, np.int64), np.zeros(n, np.int64)
    weight, fruit_weight = np.zeros(n), np.zeros(n)
    p = torch.as_tensor(points, dtype=torch.float64)
    for kf in backbone.keyframes:
        cam = kf.camera
        T = torch.as_tensor(np.linalg.inv(cam.T_world_cam), dtype=torch.float64)
        pc = p @ T[:3, :3].T + T[:3, 3]
        k = cam.intrinsics
        z = pc[:, 2]
        u = (k.fx * pc[:, 0] / z.clamp(min=1e-6) + k.cx).round().long()
        v = (k.fy * pc[:, 1] / z.clamp(min=1e-6) + k.cy).round().long()
        inside = (z > 0) & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
        idx = torch.nonzero(inside).squeeze(1)
        if len(idx) == 0:
            continue
        d = kf.depth[v[idx], u[idx]].double()
        seen = (d > 0) & ((d - z[idx]).abs() < depth_tolerance)
        idx = idx[seen]
        lab = kf.labels[v[idx], u[idx]]
        conf = kf.confidence[v[idx], u[idx]].double() ** 2
        ii = idx.numpy()
        views[ii] += 1
        weight[ii] += conf.numpy()
        is_fruit = (lab == FRUIT).numpy()
        fruit_views[ii[is_fruit]] += 1
        fruit_weight[ii[is_fruit]] += conf.numpy()[is_fruit]
    return {"views": views, "fruit_views": fruit_views, "weight": weight, "fruit_weight": fruit_weight}


def diagnose(backbone: Any, truth_points: np.ndarray, threshold: float = 0.01) -> dict[str, Any]:
    """The diagnosis of a mapped backbone against the true fruit points [M, 3] (metres).

    Returns:
        A JSON-ready dict: counts of Gaussians, fruit calls, false fruit (farther than
        ``threshold`` from any true fruit point), false fruit by fruit-probability bin and by
        birth label, keyframe votes of true and false fruit, and the missed-fruit split.
    """
    means = backbone.points()
    probs = backbone.semantic_probs().detach().double().cpu().numpy()
    p_fruit = probs[:, FRUIT]
    called = probs.argmax(axis=1) == FRUIT
    out: dict[str, Any] = {"gaussians": int(len(means)), "fruit_calls": int(called.sum())}
    if len(means) == 0 or len(truth_points) == 0:
        return out
    d_truth, _ = cKDTree(truth_points).query(means)
    false = called & (d_truth > threshold)
    true = called & ~false
    out["false_fruit"] = int(false.sum())
    out["precision"] = float(true.sum() / max(called.sum(), 1))
    bins = []
    for lo, hi in zip(P_BINS[:-1], P_BINS[1:]):
        sel = called & (p_fruit >= lo) & (p_fruit < hi)
        if sel.any():
            calls, wrong = int(sel.sum()), int((sel & false).sum())
            bins.append({"p_fruit": [lo, min(hi, 1.0)], "calls": calls, "false": wrong})
    out["calls_by_p_fruit"] = bins
    if "source_label" in backbone.store:
        born = backbone.store["source_label"].cpu().numpy()
        out["false_by_birth_label"] = {
            SemanticClass(c).name.lower(): int((false & (born == c)).sum()) for c in range(probs.shape[1])
        }
        out["true_by_birth_label"] = {
            SemanticClass(c).name.lower(): int((true & (born == c)).sum()) for c in range(probs.shape[1])
        }
    votes = keyframe_votes(backbone, means[called])
    f_sel, t_sel = false[called], true[called]

    def summary(sel: np.ndarray) -> dict[str, float]:
        if not sel.any():
            return {}
        v = votes["views"][sel]
        frac = votes["fruit_weight"][sel] / np.maximum(votes["weight"][sel], 1e-12)
        return {
            "median_views": float(np.median(v)),
            "share_seen_once_or_never": float(np.mean(v <= 1)),
            "median_fruit_vote_share": float(np.median(frac)),
            "share_fruit_vote_below_half": float(np.mean(frac < 0.5)),
        }

    out["false_fruit_votes"] = summary(f_sel)
    out["true_fruit_votes"] = summary(t_sel)
    tree_all = cKDTree(means)
    tree_called = cKDTree(means[called]) if called.any() else None
    d_any, _ = tree_all.query(truth_points)
    if tree_called is not None:
        d_called, _ = tree_called.query(truth_points)
    else:
        d_called = np.full(len(truth_points), np.inf)
    missed = d_called > threshold
    truth_votes = keyframe_votes(backbone, np.asarray(truth_points, dtype=np.float64))
    seen = truth_votes["views"] > 0
    confident = truth_votes["fruit_weight"] >= 0.25  # some keyframe said fruit with confidence >= 0.5
    out["truth_seen"] = float(np.mean(seen))
    out["truth_seen_once"] = float(np.mean(truth_votes["views"] == 1))
    out["truth_labelled_fruit_confidently"] = float(np.mean(confident))
    out["recall"] = float(np.mean(~missed))
    out["missed_no_gaussian"] = float(np.mean(missed & (d_any > threshold)))
    out["missed_not_called_fruit"] = float(np.mean(missed & (d_any <= threshold)))
    return out
