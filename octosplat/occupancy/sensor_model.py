"""The semantic inverse sensor model: per-class log-odds relative to free, their updates and read-outs.

Pure numpy formulas shared by the map, its reference implementation, the OctoMap adapter and the
gains. Nothing here stores a map.

The model (Asgharivaskasi and Atanasov's semantic OctoMap, "SSMI"):

* A voxel holds ``h`` [C], the log-odds of each occupied class against free:
  ``h[k] = log p(k) - log p(free)``. The categorical distribution over (free, class 0, ...,
  class C-1) is ``softmax([0, h])``; the occupancy log-odds is ``L = logsumexp(h)`` and
  ``p_occ = sigmoid(L)``.
* A hit of class ``c`` adds ``psi`` to ``h[c]`` and ``phi`` to every other class; a ray passing
  through adds ``phi`` to every class. Every entry is clamped to ``[logit(clamp_min),
  logit(clamp_max)]`` after each update, so ``L`` stays within ``[l_min + log C, l_max + log C]``.
* A hit without a label (an unlabelled frame) is the labelled hit marginalised over a uniform
  label: every class gets ``log((exp(psi) + (C - 1) exp(phi)) / C)``. Occupancy rises exactly as
  a labelled hit raises it from the prior, and the class distribution does not change.

Decisions on the reference code's behaviour (research notes 1.5 to 1.9), each deliberate:

* Prior: every voxel starts at ``h = -log C`` (``p_occ = 0.5``, classes uniform). The reference
  initialises voxels first seen free from an occupancy scalar of 0 but voxels first hit from
  class log-odds of 0 (``p_occ = 0.75``), so its two paths disagree; one prior keeps them equal.
  A single pass then makes a voxel free and a single hit makes it occupied, as in OctoMap.
* Evidence per frame: one update per voxel per frame (occupied wins over free), as OctoMap's
  discretised insertion does. The reference hits a voxel once per *point* after a voxel filter in
  the sensor frame, which makes the evidence depend on the filter's alignment. The hit's class is
  the confidence-weighted majority of the frame's labels inside the voxel (ties: lowest id).
* No "others" bucket and no ALPHA/BETA offsets: with the method's three classes nothing
  overflows a list of three, and the fork sets both offsets to zero.
* One ``max_range`` for hits and free space (the paper's Table II); the reference's separate
  ``raycast_range`` (0.8 m free-space cap) is not reproduced.
* The reference's floor for never-hit free voxels (``log 4 + l_min``) follows from per-class
  clamping here (``log C + l_min``); no separate floor exists.
* Unknown voxels read as the prior: ``p_occ = 0.5`` and uniform classes (the reference's ray
  run-length code uses -0.1 for each of its four entries instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def logit(p: float) -> float:
    """Log-odds of probability ``p`` in (0, 1)."""
    return float(np.log(p) - np.log1p(-p))


@dataclass(frozen=True)
class SemanticSensorModel:
    """The update increments and clamps of the semantic map, in log-odds.

    Attributes:
        num_classes: C, the number of occupied classes.
        psi: increment of the observed class on a hit.
        phi: increment of every other class on a hit and of every class on a pass.
        l_min: lower clamp of each class log-odds.
        l_max: upper clamp of each class log-odds.
        occupancy_threshold: log-odds threshold on ``L``: occupied iff ``L >= occupancy_threshold``.
    """

    num_classes: int
    psi: float
    phi: float
    l_min: float
    l_max: float
    occupancy_threshold: float = 0.0

    @property
    def prior(self) -> float:
        """Class log-odds of a voxel never observed: ``-log C`` (``p_occ = 0.5``, uniform classes)."""
        return float(-np.log(self.num_classes))

    @property
    def unlabelled_hit(self) -> float:
        """Increment of every class on a hit without a label (the hit marginalised over labels)."""
        C = self.num_classes
        return float(np.log((np.exp(self.psi) + (C - 1) * np.exp(self.phi)) / C))

    def hit_increment(self, label: int | None) -> np.ndarray:
        """[C] float64 increment of a hit of class ``label`` (None: unlabelled)."""
        if label is None:
            return np.full(self.num_classes, self.unlabelled_hit)
        inc = np.full(self.num_classes, self.phi)
        inc[label] = self.psi
        return inc

    def clamp(self, h: np.ndarray) -> np.ndarray:
        """``h`` clamped to ``[l_min, l_max]`` entry-wise (a new array)."""
        return np.clip(h, self.l_min, self.l_max)


def occupancy_logodds(h: np.ndarray) -> np.ndarray:
    """[...] occupancy log-odds ``L = logsumexp(h)`` of class log-odds ``h`` [..., C]."""
    h = np.asarray(h, dtype=np.float64)
    m = h.max(axis=-1)
    return m + np.log(np.exp(h - m[..., None]).sum(axis=-1))


def occupancy_probability(h: np.ndarray) -> np.ndarray:
    """[...] ``p_occ = sigmoid(logsumexp(h))`` of class log-odds ``h`` [..., C]."""
    return 1.0 / (1.0 + np.exp(-occupancy_logodds(h)))


def categorical(h: np.ndarray) -> np.ndarray:
    """[..., 1 + C] distribution over (free, classes): ``softmax([0, h])`` of ``h`` [..., C]."""
    h = np.asarray(h, dtype=np.float64)
    z = np.concatenate([np.zeros(h.shape[:-1] + (1,)), h], axis=-1)
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def entropy(probs: np.ndarray) -> np.ndarray:
    """[...] Shannon entropy in nats of distributions ``probs`` [..., K] (0 log 0 = 0)."""
    p = np.asarray(probs, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0.0, -p * np.log(np.where(p > 0.0, p, 1.0)), 0.0)
    return terms.sum(axis=-1)
