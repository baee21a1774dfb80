"""A small learned per-pixel classifier: colour and local-neighbourhood features into a tiny MLP.

It stands in for a learned segmentation model (Detic, CrossGSD-Seg) and shows how one plugs
in: the weights live in one ``.npz`` file (arrays plus a JSON header, read with
``allow_pickle=False``, so loading a model never runs code), named by the segmenter's config.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field
from scipy import ndimage

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext, PluginConfig, Segmentation, Segmenter
from octosplat.core.types import CLASS_NAMES, NUM_CLASSES, Frame
from octosplat_segmenters.color import rgb_to_hsv

FORMAT = "octosplat-pixel-classifier"
VERSION = 1
FEATURES = (
    "r",
    "g",
    "b",
    "s_cos_h",
    "s_sin_h",
    "s",
    "v",
    "exg",
    "exr",
    "mean5_r",
    "mean5_g",
    "mean5_b",
    "mean15_r",
    "mean15_g",
    "mean15_b",
    "std5",
)
"""Per-pixel features, in order: colour, hue on the saturation circle, excess green/red
(2g - r - b, 1.4r - g), 5x5 and 15x15 box means of the colour, 5x5 grey-level std."""


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads (None: leave as is), then restore."""
    if n is None:
        yield
        return
    prev = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(prev)


def pixel_features(rgb: np.ndarray) -> np.ndarray:
    """[H, W, F] float32 features of an RGB image [H, W, 3] uint8 (see :data:`FEATURES`)."""
    c = rgb.astype(np.float32) / 255.0
    h, s, v = rgb_to_hsv(rgb)
    rad = np.deg2rad(h)
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    grey = c.mean(axis=2)
    m5 = ndimage.uniform_filter(c, size=(5, 5, 1))
    m15 = ndimage.uniform_filter(c, size=(15, 15, 1))
    gm = ndimage.uniform_filter(grey, 5)
    std5 = np.sqrt(np.maximum(ndimage.uniform_filter(grey * grey, 5) - gm * gm, 0.0))
    feats = [r, g, b, s * np.cos(rad), s * np.sin(rad), s, v, 2 * g - r - b, 1.4 * r - g]
    feats += [m5[..., k] for k in range(3)] + [m15[..., k] for k in range(3)] + [std5]
    return np.stack(feats, axis=-1).astype(np.float32)


class PixelMLP(torch.nn.Module):
    """Standardised features -> ``hidden`` -> ``hidden`` -> class logits, ReLU between."""

    def __init__(
        self, num_features: int = len(FEATURES), hidden: int = 32, num_classes: int = NUM_CLASSES
    ) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(num_features))
        self.register_buffer("std", torch.ones(num_features))
        self.net = torch.nn.Sequential(
            torch.nn.Linear(num_features, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, num_classes),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits [N, C] of features [N, F]."""
        return self.net((x - self.mean) / self.std)


def save_model(model: PixelMLP, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
    """Write ``model`` to ``path`` (.npz): every tensor as an array, plus a JSON header."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    hidden = model.net[0].out_features
    header = {
        "format": FORMAT,
        "version": VERSION,
        "features": list(FEATURES),
        "classes": list(CLASS_NAMES),
        "hidden": hidden,
        **(meta or {}),
    }
    arrays = {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    return path


def load_model(path: str | Path) -> tuple[PixelMLP, dict[str, Any]]:
    """Read a model written by :func:`save_model` (no pickle: ``allow_pickle=False``).

    Raises:
        ValidationError: naming ``model_path`` when the file is missing or not such a model.
    """
    path = Path(path)
    if not path.is_file():
        raise ValidationError(
            "model_path", str(path), "an existing .npz file from 'octosplat segmenter train'"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        header = json.loads(arrays.pop("header").tobytes().decode())
    except (ValueError, KeyError, OSError, json.JSONDecodeError) as e:
        raise ValidationError("model_path", str(path), f"a pixel-classifier .npz ({e})") from None
    if header.get("format") != FORMAT or header.get("features") != list(FEATURES):
        raise ValidationError(
            "model_path", str(path), f"a {FORMAT} v{VERSION} model with features {FEATURES}"
        )
    if header.get("classes") != list(CLASS_NAMES):
        raise ValidationError("model_path", header.get("classes"), f"classes {list(CLASS_NAMES)}")
    model = PixelMLP(hidden=int(header["hidden"]))
    try:
        model.load_state_dict({k: torch.from_numpy(v) for k, v in arrays.items()})
    except RuntimeError as e:
        raise ValidationError("model_path", str(path), f"weights matching the header ({e})") from None
    model.eval()
    return model, header


class PixelClassifierSegmenter(Segmenter):
    """Per-pixel MLP on colour and neighbourhood features; confidence = the softmax maximum."""

    name: ClassVar[str] = "pixel_classifier"

    class Config(PluginConfig):
        """A learned per-pixel classifier."""

        type: Literal["pixel_classifier"] = "pixel_classifier"
        model_path: str = Field(
            ..., description="The .npz written by 'octosplat segmenter train --out PATH'."
        )
        batch: int = Field(131072, gt=0, description="Pixels per forward pass.")
        threads: int | None = Field(
            1, ge=1, description="Torch threads for the forward pass (null: torch's; one avoids contention)."
        )

    def __init__(self, config: Config, context: BuildContext | None = None) -> None:
        super().__init__(config, context)
        self.model, self.header = load_model(config.model_path)

    @torch.no_grad()
    def segment(self, frame: Frame) -> Segmentation:
        """Labels [H, W] int64 and confidence [H, W] float32 from ``frame.rgb``."""
        if not isinstance(frame, Frame):
            raise ValidationError("frame", type(frame).__name__, "a Frame")
        H, W = frame.height, frame.width
        x = torch.from_numpy(pixel_features(frame.rgb).reshape(H * W, -1))
        labels = torch.empty(H * W, dtype=torch.int64)
        conf = torch.empty(H * W, dtype=torch.float32)
        with torch_threads(self.config.threads):
            for i in range(0, H * W, self.config.batch):
                p = torch.softmax(self.model(x[i : i + self.config.batch]), dim=1)
                conf[i : i + self.config.batch], labels[i : i + self.config.batch] = p.max(dim=1)
        return Segmentation(labels.numpy().reshape(H, W), conf.numpy().reshape(H, W))
