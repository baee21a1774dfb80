"""Colour-threshold segmentation in HSV, as the paper uses in simulation: saturated red to
yellow hues are fruit, green hues are leaves, the rest background; the confidence grows with
the margin by which a pixel clears its class's thresholds."""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import PluginConfig, Segmentation, Segmenter
from octosplat.core.types import Frame, SemanticClass


def rgb_to_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue [H, W] in degrees [0, 360), saturation and value [H, W] in [0, 1] of uint8 ``rgb``."""
    scale = np.float32(1.0 / 255.0)
    r, g, b = (rgb[..., k].astype(np.float32) * scale for k in range(3))
    v = np.maximum(np.maximum(r, g), b)
    span = v - np.minimum(np.minimum(r, g), b)
    inv = np.divide(np.float32(1.0), span, out=np.zeros_like(span), where=span > 0)
    s = np.divide(span, v, out=np.zeros_like(span), where=v > 0)
    # sector formula: red max -> (g - b) / span, green max -> 2 + (b - r) / span, blue max -> 4 + ...
    h = np.where(v == r, (g - b) * inv, np.where(v == g, 2.0 + (b - r) * inv, 4.0 + (r - g) * inv))
    h = np.float32(60.0) * h
    h[h < 0] += np.float32(360.0)
    h[span <= 0] = 0.0
    return h.astype(np.float32, copy=False), s, v


def _hue_margin(h: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Signed distance in degrees of hue ``h`` inside the (wrapping) interval [lo, hi]."""
    width = (hi - lo) % 360.0
    d = (h - lo) % 360.0
    inside = np.minimum(d, width - d)
    outside = -np.minimum(d - width, 360.0 - d)
    return np.where(d <= width, inside, outside)


class ColorSegmenter(Segmenter):
    """HSV thresholds with a margin-based confidence."""

    name: ClassVar[str] = "color"

    class Config(PluginConfig):
        """Colour-threshold segmentation."""

        type: Literal["color"] = "color"
        fruit_hue: tuple[float, float] = Field(
            (335.0, 62.0), description="Hue interval of fruit, degrees (wraps through red at 0)."
        )
        leaf_hue: tuple[float, float] = Field((68.0, 170.0), description="Hue interval of leaves, degrees.")
        fruit_min_saturation: float = Field(0.55, ge=0, le=1, description="Least saturation of fruit.")
        leaf_min_saturation: float = Field(0.25, ge=0, le=1, description="Least saturation of leaves.")
        min_value: float = Field(0.08, ge=0, le=1, description="Least brightness of fruit and leaves.")
        margin_scale: float = Field(
            0.15,
            gt=0,
            description="Margin (saturation/value units; x100 degrees for hue) that gives confidence 1.",
        )

    def segment(self, frame: Frame) -> Segmentation:
        """Labels [H, W] int64 and confidence [H, W] float32 in [0.5, 1] from ``frame.rgb``."""
        if not isinstance(frame, Frame):
            raise ValidationError("frame", type(frame).__name__, "a Frame")
        c = self.config
        h, s, v = rgb_to_hsv(frame.rgb)
        k = c.margin_scale

        def margin(hue: tuple[float, float], s_min: float) -> np.ndarray:
            m = np.minimum(_hue_margin(h, *hue) / (100.0 * k), (s - s_min) / k)
            return np.minimum(m, (v - c.min_value) / k)

        fruit = margin(c.fruit_hue, c.fruit_min_saturation)
        leaf = margin(c.leaf_hue, c.leaf_min_saturation)
        labels = np.full(h.shape, int(SemanticClass.BACKGROUND), np.int64)
        best = np.maximum(fruit, leaf)
        labels[(fruit >= 0) & (fruit >= leaf)] = int(SemanticClass.FRUIT)
        labels[(leaf >= 0) & (leaf > fruit)] = int(SemanticClass.LEAF)
        strength = np.where(best >= 0, best, -best)  # background: how far outside both classes
        conf = 0.5 + 0.5 * np.clip(strength, 0.0, 1.0)
        return Segmentation(labels, conf.astype(np.float32))
