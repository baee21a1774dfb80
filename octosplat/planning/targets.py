"""Fruit targets: DBSCAN clusters of converged fruit Gaussians, or of fruit voxels (occupancy-only).

The pipeline clusters the Gaussians its backbone's class rule calls fruit
(:func:`targets_from_fruit_points`); :func:`targets_from_gaussians` applies the same rule to raw
class probabilities. Points are first pooled on a fine grid (counts become DBSCAN sample weights),
which keeps clustering fast for dense splats. Nothing here samples viewpoints.
"""

from __future__ import annotations

import logging

import numpy as np
from pydantic import Field
from sklearn.cluster import DBSCAN

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import OccupancyMap, PluginConfig
from octosplat.core.types import SemanticClass, Target

log = logging.getLogger(__name__)


class TargetConfig(PluginConfig):
    """How fruit targets are found (``sampler.targets``); defaults are the paper's Table II."""

    eps: float = Field(0.02, gt=0, description="DBSCAN neighbourhood radius in metres.")
    min_samples: int = Field(10, ge=1, description="DBSCAN minimum points (Gaussians) per cluster core.")
    fruit_class: int = Field(int(SemanticClass.FRUIT), ge=0, description="Class id of the target semantics.")
    pool: float | None = Field(
        None,
        ge=0,
        description="Cell (m) points are pooled on before DBSCAN, counts as weights (null: eps / 4; 0: off).",
    )
    occupancy_eps: float | None = Field(
        None,
        gt=0,
        description="DBSCAN radius over fruit voxel centres (null: 1.8 voxels, joining 26-neighbours).",
    )
    occupancy_min_samples: int = Field(3, ge=1, description="DBSCAN minimum fruit voxels per cluster core.")


def cluster_targets(
    points: np.ndarray, eps: float, min_samples: int, pool: float = 0.0, kind: str = "fruit"
) -> list[Target]:
    """DBSCAN clusters of ``points`` [N, 3] (metres) as :class:`Target` s, largest first.

    Args:
        points: [N, 3] finite positions.
        eps: neighbourhood radius, metres.
        min_samples: minimum neighbourhood weight of a core point.
        pool: cell size for pooling before clustering (0: cluster the raw points). A pooled
            cell is one DBSCAN sample at the mean of its points, weighted by their count; every
            original point then takes its cell's cluster, so centroids and extents stay exact.
        kind: the targets' kind.

    Returns:
        Targets with the centroid (mean of the members), the axis-aligned extent and the
        number of member points; noise points belong to none.
    """
    if len(points) == 0:
        return []
    if pool > 0:
        cells = np.floor(points / pool).astype(np.int64)
        _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        sums = np.zeros((len(counts), 3))
        np.add.at(sums, inverse, points)
        samples, weights = sums / counts[:, None], counts.astype(np.float64)
    else:
        inverse = np.arange(len(points))
        samples, weights = points, np.ones(len(points))
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(samples, sample_weight=weights).labels_[inverse]
    targets = []
    for lab in np.unique(labels[labels >= 0]):
        member = points[labels == lab]
        targets.append(
            Target(
                centroid=member.mean(axis=0),
                extent=member.max(axis=0) - member.min(axis=0),
                num_points=len(member),
                kind=kind,
            )
        )
    targets.sort(key=lambda t: -t.num_points)
    return targets


def converged_fruit(
    points: np.ndarray, class_probs: np.ndarray, config: TargetConfig, min_probability: float = 0.5
) -> np.ndarray:
    """The rows of ``points`` [N, 3] whose class distribution ``class_probs`` [N, C] converged to
    fruit: fruit is the likeliest class with a probability above ``min_probability`` (the
    backbones' default class rule, ``backbone.class_rule``).

    Rows are normalised to sum to one (scores are accepted); rows with a non-finite or negative
    entry, a zero sum or a non-finite position are ignored and counted in the log.

    Raises:
        ValidationError: when the shapes disagree or the fruit class is not a column.
    """
    points = np.asarray(points, dtype=np.float64)
    probs = np.asarray(class_probs, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValidationError("targets.points", f"shape {points.shape}", "[N, 3] metres")
    if probs.ndim != 2 or len(probs) != len(points):
        raise ValidationError("targets.class_probs", f"shape {probs.shape}", f"[{len(points)}, C]")
    if config.fruit_class >= probs.shape[1]:
        raise ValidationError(
            "targets.fruit_class", config.fruit_class, f"a column of the [N, {probs.shape[1]}] probabilities"
        )
    total = probs.sum(axis=1)
    good = np.all(np.isfinite(probs), axis=1) & np.all(probs >= 0, axis=1) & (total > 0)
    good &= np.all(np.isfinite(points), axis=1)
    if not good.all():
        log.warning(
            "targets: ignored %d Gaussians with invalid positions or class probabilities", int((~good).sum())
        )
    p = probs[good] / total[good, None]
    fruit = (p[:, config.fruit_class] > min_probability) & (p.argmax(axis=1) == config.fruit_class)
    return points[good][fruit]


def targets_from_gaussians(
    points: np.ndarray,
    class_probs: np.ndarray,
    config: TargetConfig | None = None,
    min_probability: float = 0.5,
) -> list[Target]:
    """Fruit targets of a splat map: DBSCAN over the centres [N, 3] of converged fruit Gaussians
    (:func:`converged_fruit`)."""
    config = config or TargetConfig()
    return targets_from_fruit_points(converged_fruit(points, class_probs, config, min_probability), config)


def targets_from_fruit_points(fruit: np.ndarray, config: TargetConfig | None = None) -> list[Target]:
    """Fruit targets: DBSCAN over fruit Gaussian centres [N, 3] (metres), already classified."""
    config = config or TargetConfig()
    fruit = np.asarray(fruit, dtype=np.float64).reshape(-1, 3)
    fruit = fruit[np.all(np.isfinite(fruit), axis=1)]
    pool = config.eps / 4.0 if config.pool is None else config.pool
    targets = cluster_targets(fruit, config.eps, config.min_samples, pool)
    log.debug("targets: %d clusters from %d converged fruit Gaussians", len(targets), len(fruit))
    return targets


def targets_from_occupancy(occupancy: OccupancyMap, config: TargetConfig | None = None) -> list[Target]:
    """Fruit targets of the occupancy-only baseline: DBSCAN over the centres of fruit voxels.

    The radius defaults to 1.8 voxels so that face, edge and corner neighbours join (voxel
    centres are a grid; the Gaussian radius of 0.02 m would find nothing at 0.05 m).
    """
    config = config or TargetConfig()
    centres = np.asarray(occupancy.occupied_points(label=config.fruit_class), dtype=np.float64).reshape(-1, 3)
    eps = config.occupancy_eps if config.occupancy_eps is not None else 1.8 * occupancy.resolution
    return cluster_targets(centres, eps, config.occupancy_min_samples, pool=0.0)
