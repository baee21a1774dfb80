"""Checks shared by the segmenter tests."""

from __future__ import annotations

import numpy as np

from octosplat.core.interfaces import Segmentation
from octosplat.core.types import NUM_CLASSES, Frame


def balanced_accuracy(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean per-class recall over the classes present (chance: 1 / number of classes)."""
    return float(np.mean([np.mean(pred[true == c] == c) for c in range(NUM_CLASSES) if np.any(true == c)]))


def check_segmentation(seg: Segmentation, frame: Frame) -> None:
    assert seg.labels.shape == (frame.height, frame.width) and seg.labels.dtype == np.int64
    assert seg.confidence.shape == (frame.height, frame.width) and seg.confidence.dtype == np.float32
    assert seg.labels.min() >= 0 and seg.labels.max() < NUM_CLASSES
    assert np.all(np.isfinite(seg.confidence)) and seg.confidence.min() >= 0 and seg.confidence.max() <= 1
    frame.with_segmentation(seg.labels, seg.confidence)  # the frame accepts it
