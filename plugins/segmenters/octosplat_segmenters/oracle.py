"""Oracle segmenters for annotated (simulated) frames: the ground truth itself, and the ground
truth with the paper's object-level noise (each object keeps its class with probability P).

They read only the frame's documented annotations (:class:`~octosplat.core.types.GroundTruth`:
``labels``, ``instances`` and ``stuff``), so any source that fills them in will do."""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext, PluginConfig, Segmentation, Segmenter
from octosplat.core.label_noise import object_label_noise
from octosplat.core.types import Frame, GroundTruth


def require_ground_truth(frame: Frame) -> GroundTruth:
    """The frame's simulator annotations, or a clear error for a frame without them."""
    if not isinstance(frame, Frame):
        raise ValidationError("frame", type(frame).__name__, "a Frame")
    if frame.ground_truth is None:
        raise ValidationError(
            "frame.ground_truth", None, "simulator ground truth (oracle segmenters need simulated frames)"
        )
    return frame.ground_truth


class OracleSegmenter(Segmenter):
    """The true class of every pixel, with confidence 1."""

    name: ClassVar[str] = "oracle"

    class Config(PluginConfig):
        """Ground-truth segmentation (simulation only)."""

        type: Literal["oracle"] = "oracle"

    def segment(self, frame: Frame) -> Segmentation:
        """Labels [H, W] int64 from ``frame.ground_truth``; confidence [H, W] float32 ones."""
        gt = require_ground_truth(frame)
        return Segmentation(gt.labels.astype(np.int64), np.ones(gt.labels.shape, np.float32))


class NoisyOracleSegmenter(Segmenter):
    """Ground truth with object-level noise: each object mask in a frame keeps its true class
    with probability ``p_correct``, otherwise takes one of the other classes uniformly; the
    confidence is P when right and (1 - P) / 2 when wrong (the paper's simulation protocol).
    Draws are a pure function of (seed, frame id, instance id)."""

    name: ClassVar[str] = "noisy_oracle"

    class Config(PluginConfig):
        """Noisy ground-truth segmentation (simulation only)."""

        type: Literal["noisy_oracle"] = "noisy_oracle"
        p_correct: float = Field(
            0.7, ge=0.0, le=1.0, description="P_gt: probability an object keeps its true class (Table II)."
        )
        seed: int | None = Field(None, ge=0, description="Noise seed (null: the run's seed).")
        noise_on_stuff: bool = Field(
            False,
            description="Also flip amorphous surfaces (ground, walls) as if they were object masks; "
            "a segmenter outputs masks for objects only, so by default they keep their class "
            "(the frame's ground_truth.stuff mask; a frame without one flips every object).",
        )

    def __init__(self, config: Config, context: BuildContext | None = None) -> None:
        super().__init__(config, context)
        self.seed = config.seed if config.seed is not None else abs(int(self.context.seed))

    def segment(self, frame: Frame) -> Segmentation:
        """Noisy labels [H, W] int64 and confidence [H, W] float32 for a simulated frame."""
        gt = require_ground_truth(frame)
        stuff = None if self.config.noise_on_stuff else gt.stuff
        labels, conf = object_label_noise(
            gt.labels, gt.instances, self.config.p_correct, self.seed, frame.frame_id, keep=stuff
        )
        return Segmentation(labels, conf)
