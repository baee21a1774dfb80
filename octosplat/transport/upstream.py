"""The ``upstream`` segmenter: frames arrive segmented (the robot or a camera node segments them
before the transport, ``transport.expect_labels: true``), and their labels and confidence are used
as they are."""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig, Segmentation, Segmenter
from octosplat.core.types import Frame


class UpstreamSegmenter(Segmenter):
    """Passes on the labels and confidence a frame already carries."""

    name: ClassVar[str] = "upstream"

    class Config(PluginConfig):
        """Segmentation done before the transport (set ``transport.expect_labels: true``)."""

        type: Literal["upstream"] = "upstream"

    def segment(self, frame: Frame) -> Segmentation:
        """The frame's labels [H, W] int64 and confidence [H, W] float32.

        Raises:
            ValidationError: naming ``frame.labels`` for a frame that arrived unsegmented.
        """
        if frame.labels is None or frame.confidence is None:
            raise ValidationError(
                "frame.labels",
                None,
                "labels and confidence segmented upstream (transport.expect_labels: true and a robot "
                "that publishes them), or another segmenter",
            )
        return Segmentation(np.asarray(frame.labels, np.int64), np.asarray(frame.confidence, np.float32))
