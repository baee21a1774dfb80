"""A user's exported semantic-segmentation model (ONNX), run with onnxruntime.

The model reads one float32 image [1, 3, h, w] (RGB, scaled to [0, 1], then normalised with
``(x - mean) / std``) and writes per-class scores [1, C, h, w] (NCHW). The frame's RGB is resized
to the model input (bilinear), the model's class of highest score is mapped to fruit / leaf /
background through ``class_map`` (unmapped classes are background), and the confidence is that
class's softmax probability. Labels come back to the frame size by nearest neighbour, the
confidence bilinearly.

Scores: with ``scores: auto`` an output written by a ``Softmax`` node is taken as probabilities
as they are; any other output is taken as logits and a softmax over the class axis is applied.
Set ``scores: probabilities`` or ``scores: logits`` to say so explicitly.

Install: ``pip install 'octosplat-segmenters[onnx]'`` (onnxruntime's CPU wheel on x86_64). On a
Jetson install NVIDIA's ``onnxruntime-gpu`` wheel for its JetPack instead, which offers the
TensorRT and CUDA execution providers; ``providers: auto`` picks TensorRT, then CUDA, then CPU,
among those onnxruntime offers. The model file is read from the local disk; nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext, PluginConfig, Segmentation, Segmenter
from octosplat.core.types import Frame, SemanticClass

AUTO_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
"""Execution providers ``providers: auto`` tries, best first (those onnxruntime offers)."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def resolve_providers(requested: list[str] | Literal["auto"], available: list[str]) -> list[str]:
    """Execution providers to open the session with, best first.

    Args:
        requested: ``"auto"`` or an explicit list of onnxruntime provider names.
        available: ``onnxruntime.get_available_providers()``.

    Raises:
        ValidationError: naming ``providers`` when an explicit one is not available.
    """
    if requested == "auto":
        return [p for p in AUTO_PROVIDERS if p in available] or list(available)
    missing = [p for p in requested if p not in available]
    if missing or not requested:
        raise ValidationError("providers", requested, f"'auto' or a non-empty list of {available}")
    return list(requested)


def output_is_softmax(model_path: Path, output_name: str) -> bool:
    """Whether the graph output ``output_name`` is written by a Softmax node (needs ``onnx``)."""
    import onnx

    graph = onnx.load(str(model_path), load_external_data=False).graph
    return any(n.op_type == "Softmax" and output_name in n.output for n in graph.node)


def nearest_index(n_out: int, n_in: int) -> np.ndarray:
    """[n_out] int64 source index of each output pixel for a nearest-neighbour resize (centres)."""
    return np.minimum(((np.arange(n_out) + 0.5) * (n_in / n_out)).astype(np.int64), n_in - 1)


class OnnxSegmenter(Segmenter):
    """A semantic-segmentation ONNX model; confidence = the chosen class's probability."""

    name: ClassVar[str] = "onnx"

    class Config(PluginConfig):
        """An exported semantic-segmentation model run with onnxruntime."""

        type: Literal["onnx"] = "onnx"
        model_path: str = Field(..., description="Local .onnx file of the model (never downloaded).")
        class_map: dict[int, Literal["fruit", "leaf", "background"]] = Field(
            ..., description="Model class index -> fruit / leaf / background; unmapped: background."
        )
        input_size: tuple[int, int] | None = Field(
            None,
            description="Model input [height, width] in pixels (null: the model's fixed size, or "
            "the frame's size where the model takes any).",
        )
        mean: tuple[float, float, float] = Field(
            IMAGENET_MEAN, description="Per-channel RGB mean subtracted from [0, 1] colour."
        )
        std: tuple[float, float, float] = Field(
            IMAGENET_STD, description="Per-channel RGB std the colour is divided by."
        )
        input_name: str | None = Field(None, description="Model input to feed (null: its first).")
        output_name: str | None = Field(None, description="Model output of scores (null: its first).")
        scores: Literal["auto", "logits", "probabilities"] = Field(
            "auto",
            description="What the output holds; auto: probabilities when a Softmax node writes it.",
        )
        providers: list[str] | Literal["auto"] = Field(
            "auto",
            description="onnxruntime execution providers, best first; auto: TensorRT, CUDA, CPU "
            "among those available.",
        )
        threads: int | None = Field(
            None, ge=1, description="onnxruntime intra-op threads (null: onnxruntime's default)."
        )

    def __init__(self, config: Config, context: BuildContext | None = None) -> None:
        super().__init__(config, context)
        path = Path(config.model_path)
        if not path.is_file():
            raise ValidationError("model_path", str(path), "an existing local .onnx file")
        if any(k < 0 for k in config.class_map):
            raise ValidationError("class_map", config.class_map, "non-negative class indices")
        if config.input_size is not None and min(config.input_size) < 1:
            raise ValidationError("input_size", config.input_size, "[height, width] of positive ints")
        if any(s <= 0 for s in config.std):
            raise ValidationError("std", config.std, "positive values")
        try:
            import onnxruntime as ort
        except ImportError:
            raise ValidationError(
                "type", "onnx", "onnxruntime installed (pip install 'octosplat-segmenters[onnx]')"
            ) from None
        self.providers = resolve_providers(config.providers, ort.get_available_providers())
        options = ort.SessionOptions()
        if config.threads is not None:
            options.intra_op_num_threads = config.threads
        try:
            self.session = ort.InferenceSession(str(path), options, providers=self.providers)
        except Exception as e:  # onnxruntime raises its own types for unreadable models
            raise ValidationError(
                "model_path", str(path), f"an ONNX model onnxruntime can load ({e})"
            ) from None
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = [o.name for o in self.session.get_outputs()]
        self.input_name = config.input_name or next(iter(inputs))
        self.output_name = config.output_name or outputs[0]
        if self.input_name not in inputs:
            raise ValidationError("input_name", self.input_name, f"one of the model's inputs {list(inputs)}")
        if self.output_name not in outputs:
            raise ValidationError("output_name", self.output_name, f"one of the model's outputs {outputs}")
        shape = inputs[self.input_name].shape
        if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != 3):
            raise ValidationError(
                "input_name", f"{self.input_name} of shape {shape}", "an [N, 3, H, W] input"
            )
        fixed = tuple(shape[2:]) if all(isinstance(s, int) for s in shape[2:]) else None
        if config.input_size is not None and fixed is not None and tuple(config.input_size) != fixed:
            raise ValidationError(
                "input_size", config.input_size, f"the model's fixed input size {list(fixed)}"
            )
        self.input_size: tuple[int, int] | None = tuple(config.input_size) if config.input_size else fixed
        if config.scores == "auto":
            self.probabilities = output_is_softmax(path, self.output_name)
        else:
            self.probabilities = config.scores == "probabilities"
        self._mean = np.asarray(config.mean, np.float32).reshape(1, 3, 1, 1)
        self._std = np.asarray(config.std, np.float32).reshape(1, 3, 1, 1)

    def _lut(self, num_classes: int) -> np.ndarray:
        """[C] int64 project class of each model class (unmapped: background).

        Raises:
            ValidationError: naming ``class_map`` when it maps a class the model does not have.
        """
        beyond = sorted(k for k in self.config.class_map if k >= num_classes)
        if beyond:
            raise ValidationError(
                "class_map", beyond, f"class indices below the model's {num_classes} output classes"
            )
        lut = np.full(num_classes, int(SemanticClass.BACKGROUND), np.int64)
        for k, name in self.config.class_map.items():
            lut[k] = int(SemanticClass[name.upper()])
        return lut

    def _scores(self, rgb: np.ndarray) -> np.ndarray:
        """[C, h, w] float32 class probabilities at the model's input size."""
        H, W = rgb.shape[:2]
        x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float().div_(255.0)
        h, w = self.input_size or (H, W)
        if (h, w) != (H, W):
            x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        x = (x.numpy() - self._mean) / self._std
        out = self.session.run([self.output_name], {self.input_name: x.astype(np.float32)})[0]
        out = np.asarray(out)
        if out.ndim != 4 or out.shape[0] != 1:
            raise ValidationError(
                "output_name", f"{self.output_name} of shape {out.shape}", "[1, C, h, w] scores"
            )
        s = torch.from_numpy(np.ascontiguousarray(out[0], dtype=np.float32))
        return (s if self.probabilities else torch.softmax(s, dim=0)).numpy()

    def segment(self, frame: Frame) -> Segmentation:
        """Labels [H, W] int64 and confidence [H, W] float32 in [0, 1] from ``frame.rgb``."""
        if not isinstance(frame, Frame):
            raise ValidationError("frame", type(frame).__name__, "a Frame")
        H, W = frame.height, frame.width
        p = self._scores(frame.rgb)
        cls = p.argmax(axis=0)
        conf = np.take_along_axis(p, cls[None], axis=0)[0]
        labels = self._lut(p.shape[0])[cls]
        if labels.shape != (H, W):
            rows, cols = nearest_index(H, labels.shape[0]), nearest_index(W, labels.shape[1])
            labels = labels[rows[:, None], cols[None, :]]
            c = torch.from_numpy(np.ascontiguousarray(conf, np.float32))[None, None]
            conf = F.interpolate(c, size=(H, W), mode="bilinear", align_corners=False)[0, 0].numpy()
        conf = np.clip(conf, 0.0, 1.0).astype(np.float32)
        return Segmentation(np.ascontiguousarray(labels, np.int64), conf)
