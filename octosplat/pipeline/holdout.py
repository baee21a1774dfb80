"""Held-out frames of a replayed recording: novel-view metrics without ground truth.

The paper's laboratory and greenhouse protocol: every ``N``-th recorded frame (the ``N``-th,
``2N``-th, ... frame, so the first frame is always mapped) is kept out of mapping. It is segmented
(so that it has labels) but never enters the occupancy map or the splat backbone. After the last
frame the map is rendered at each held-out camera pose and scored against that frame itself with
:func:`octosplat.eval.views.view_metrics`:

* reference labels are the segmenter's labels with confidence above ``eval.views.confidence_threshold``
  (tau = 0.4, the robust mapping threshold); other pixels are ignored (mIoU);
* PSNR, SSIM and depth L1 are masked to those confident fruit pixels that were rendered; depth L1
  uses only pixels with valid sensor depth (finite, > 0, <= ``eval.views.max_depth``);
* a held-out frame without confident fruit pixels has no PSNR/SSIM/depth L1 (``None``): it is left
  out of those means and only scored for mIoU. Each mean states over how many frames it was taken.

Any simulator ground truth the recording carries is dropped from the reference, so a simulated
recording is scored exactly as a real one would be.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

from octosplat.core.errors import ValidationError
from octosplat.core.types import Frame

log = logging.getLogger(__name__)

__all__ = ["HoldoutSet", "is_held_out"]


def is_held_out(index: int, every: int | None) -> bool:
    """Whether the ``index``-th (0-based) replayed frame is held out with ``--holdout-every every``.

    Args:
        index: position of the frame in the replay, from 0.
        every: hold out every ``every``-th frame (>= 2), or None / 0 to map every frame.

    Raises:
        ValidationError: for ``every`` == 1 or negative (nothing would be mapped).
    """
    if not every:
        return False
    if every < 2:
        raise ValidationError("bag.holdout_every", every, "an integer >= 2 or null")
    return (index + 1) % every == 0


class HoldoutSet:
    """The held-out reference frames of one replay, and their scores once the map is final."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []

    def add(self, frame: Frame) -> None:
        """Keep a segmented frame (labels and confidence set) as a reference; its ground truth,
        if any, is dropped.

        Raises:
            ValidationError: when the frame carries no labels.
        """
        if frame.labels is None:
            raise ValidationError("holdout.labels", None, "a segmented frame")
        self.frames.append(dataclasses.replace(frame, ground_truth=None))

    def __len__(self) -> int:
        return len(self.frames)

    def evaluate(self, backbone: Any, config: Any | None = None) -> dict[str, Any]:
        """Render ``backbone`` at every held-out pose and score it against the held-out frame.

        Args:
            backbone: the final splat map (``render(intrinsics, T_world_cam)``), or None.
            config: :class:`~octosplat.eval.views.ViewMetricsConfig` (the paper's protocol if None).

        Returns:
            ``{"frames": held-out frames, "scored_frames": frames rendered and scored,
            "psnr", "ssim", "depth_l1_m", "miou": per-metric mean over the frames where it is
            defined (None if none), "counts": {metric: frames in that mean},
            "dataset_miou": mIoU of the summed confusion matrix}``.
        """
        from octosplat.eval.views import aggregate_view_metrics, view_metrics

        out: dict[str, Any] = {
            "frames": len(self.frames),
            "scored_frames": 0,
            "psnr": None,
            "ssim": None,
            "depth_l1_m": None,
            "miou": None,
            "counts": {"psnr": 0, "ssim": 0, "depth_l1_m": 0, "miou": 0},
            "dataset_miou": None,
        }
        if backbone is None or not self.frames:
            return out
        scored = []
        for frame in self.frames:
            render = backbone.render(frame.intrinsics, frame.T_world_cam)
            scored.append(view_metrics(render, frame, config))
        s = aggregate_view_metrics(scored)
        pairs = (("psnr", s.psnr), ("ssim", s.ssim), ("depth_l1_m", s.depth_l1), ("miou", s.miou))
        for key, summary in pairs:
            out[key] = summary.mean
            out["counts"][key] = summary.count
        out["scored_frames"] = len(scored)
        out["dataset_miou"] = s.dataset_miou
        log.info("held-out frames: %s", {k: out[k] for k in ("frames", "psnr", "ssim", "depth_l1_m", "miou")})
        return out
