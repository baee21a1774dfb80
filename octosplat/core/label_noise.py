"""Object-level label noise (the paper's simulated segmentation protocol) and the counter-based
random numbers behind it.

Every object instance in a frame keeps its true class with probability P, otherwise takes one of
the other classes uniformly; the confidence is P where the label is right and (1 - P) / (C - 1)
where it is wrong. Draws are a pure function of (seed, frame id, instance id), so an object's
label does not depend on what else is in view. Used by oracle segmenters on annotated frames
(:class:`~octosplat.core.types.GroundTruth`) and by the simulator's motion failures.
"""

from __future__ import annotations

import numpy as np

from octosplat.core.types import NUM_CLASSES


def _mix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def instance_uniforms(seed: int, frame_id: int, ids: np.ndarray, stream: int) -> np.ndarray:
    """[N] float64 uniform numbers in [0, 1), one per instance id, a pure function of
    (seed, frame id, instance id, stream): an object's draw does not depend on what else is in view."""
    with np.errstate(over="ignore"):
        key = (
            np.uint64(abs(int(seed))) * np.uint64(0x9E3779B97F4A7C15)
            + np.uint64(abs(int(frame_id))) * np.uint64(0xD1B54A32D192ED03)
            + np.uint64(int(stream)) * np.uint64(0x8CB92BA72F3D8DD7)
        )
        x = _mix64(np.asarray(ids, np.int64).astype(np.uint64) + _mix64(np.array([key], np.uint64)))
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def object_label_noise(
    labels: np.ndarray,
    instances: np.ndarray,
    p_correct: float,
    seed: int,
    frame_id: int,
    num_classes: int = NUM_CLASSES,
    keep: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's object-level segmentation noise.

    Args:
        labels: [H, W] int64 true class per pixel.
        instances: [H, W] int64 instance id per pixel, -1 where nothing was hit (kept as is).
        p_correct: P, the chance an object keeps its true class.
        seed: noise seed.
        frame_id: the frame's id (each frame draws anew).
        num_classes: C.
        keep: [H, W] bool pixels that keep their true label with confidence P whatever their
            instance draws (amorphous surfaces such as the ground, which no segmenter masks as
            objects), or None.

    Returns:
        labels [H, W] int64 and confidence [H, W] float32: P where right, (1 - P) / (C - 1)
        where wrong.
    """
    instances = np.asarray(instances, np.int64)
    ids = np.arange(-1, max(int(instances.max(initial=-1)), -1) + 1)  # table row = instance id + 1
    keep_draw = instance_uniforms(seed, frame_id, ids, 1) < p_correct
    shift = 1 + np.floor(instance_uniforms(seed, frame_id, ids, 2) * (num_classes - 1)).astype(np.int64)
    keep_draw[0] = True  # pixels that hit nothing keep their (background) label
    row = instances + 1
    k = keep_draw[row]
    if keep is not None:
        k = k | np.asarray(keep, dtype=bool)
    out = np.where(k, labels, (labels + shift[row]) % num_classes).astype(np.int64)
    wrong = (1.0 - p_correct) / (num_classes - 1)
    conf = np.where(k, np.float32(p_correct), np.float32(wrong)).astype(np.float32)
    return out, conf
