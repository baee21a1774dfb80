"""Training of the pixel classifier on simulator frames, and the ``octosplat segmenter train``
command. Frames come from the held-out novel views of scenes built through the plugin registry
and observed through the public scene interface (a
:class:`~octosplat.core.interfaces.GroundTruthScene`, whose frames carry ground-truth labels);
pixels are sampled class-balanced; a few hundred Adam steps on CPU take seconds."""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np
import torch

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext, GroundTruthScene
from octosplat.core.types import NUM_CLASSES, CameraIntrinsics, Frame
from octosplat_segmenters.pixel_classifier import PixelMLP, pixel_features, save_model, torch_threads

log = logging.getLogger(__name__)

DEFAULT_SCENES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("greenhouse", {"row": 1}),
    ("greenhouse", {"row": 3}),
    ("greenhouse", {"row": 5}),
    ("lab", {}),
    ("greenhouse_pots", {}),
)
"""Training scenes: one row of each crop variant, the lab and the potted greenhouse."""

HELD_OUT_SCENES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("greenhouse", {"row": 2, "replica": 2}),
    ("greenhouse", {"row": 6, "replica": 2}),
)
"""Rows not trained on, for the validation figures the command prints."""

TRAINING_HFOV_DEG = 69.4
"""Horizontal field of view of the training camera, degrees (a D435-class colour camera)."""


def scene_frames(
    scenes: Iterable[tuple[str, dict[str, Any]]],
    frames_per_scene: int,
    intrinsics: CameraIntrinsics,
    seed: int,
) -> Iterator[Frame]:
    """Observed frames from held-out novel views of each ``(scene name, options)``.

    Each scene is built through the plugin registry as the pipeline builds it (``options`` and
    ``seed`` go into its config) and observed with :meth:`~octosplat.core.interfaces.Scene.observe`.

    Raises:
        ValidationError: naming ``scene`` for a scene without ground truth (no labels to train on).
    """
    from octosplat.plugins import get_registry

    registry = get_registry()
    context = BuildContext(intrinsics=intrinsics, seed=seed, registry=registry)
    for name, options in scenes:
        config = registry.get("scene", name).Config(**{"seed": seed, **options})
        scene = registry.build("scene", config, context)
        if not isinstance(scene, GroundTruthScene):
            raise ValidationError("scene", name, "a scene with ground truth (a GroundTruthScene)")
        for T in scene.novel_view_poses(frames_per_scene, seed=seed + 101):
            yield scene.observe(intrinsics, T)


def sample_pixels(
    frames: Iterable[Frame], per_frame: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Features [N, F] and true classes [N] of up to ``per_frame`` pixels per frame, split evenly
    over the classes present (class-balanced, so thin leaves and small fruits are not drowned)."""
    xs, ys = [], []
    for frame in frames:
        feats = pixel_features(frame.rgb)
        feats = feats.reshape(-1, feats.shape[-1])
        labels = frame.ground_truth.labels.reshape(-1)
        present = [c for c in range(NUM_CLASSES) if np.any(labels == c)]
        for c in present:
            idx = np.flatnonzero(labels == c)
            take = rng.choice(idx, size=min(len(idx), per_frame // len(present)), replace=False)
            xs.append(feats[take])
            ys.append(labels[take])
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64)


def train_classifier(
    x: np.ndarray,
    y: np.ndarray,
    hidden: int = 32,
    steps: int = 600,
    batch: int = 4096,
    lr: float = 3e-3,
    seed: int = 0,
) -> tuple[PixelMLP, dict[str, float]]:
    """Fit a :class:`PixelMLP` by Adam on cross-entropy; returns the model and final statistics.

    Runs on one torch thread: for a network this small, more threads only wait on each other.
    """
    with torch_threads(1):
        return _train(x, y, hidden, steps, batch, lr, seed)


def _train(
    x: np.ndarray, y: np.ndarray, hidden: int, steps: int, batch: int, lr: float, seed: int
) -> tuple[PixelMLP, dict[str, float]]:
    torch.manual_seed(seed)
    model = PixelMLP(num_features=x.shape[1], hidden=hidden)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    model.mean.copy_(xt.mean(dim=0))
    model.std.copy_(xt.std(dim=0).clamp_min(1e-3))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gen = torch.Generator().manual_seed(seed)
    loss = torch.tensor(0.0)
    for _ in range(steps):
        idx = torch.randint(0, len(xt), (min(batch, len(xt)),), generator=gen)
        loss = torch.nn.functional.cross_entropy(model(xt[idx]), yt[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    model.eval()
    with torch.no_grad():
        acc = float((model(xt).argmax(dim=1) == yt).float().mean())
    return model, {"train_loss": float(loss.detach()), "train_accuracy": acc}


def per_class_iou(pred: np.ndarray, true: np.ndarray) -> list[float]:
    """IoU of each class (NaN where a class is absent from both)."""
    out = []
    for c in range(NUM_CLASSES):
        inter = np.sum((pred == c) & (true == c))
        union = np.sum((pred == c) | (true == c))
        out.append(float(inter / union) if union else float("nan"))
    return out


def run_train(args: argparse.Namespace) -> int:
    """The ``octosplat segmenter train`` command."""
    from octosplat_segmenters.pixel_classifier import PixelClassifierSegmenter

    t0 = time.perf_counter()
    intrinsics = CameraIntrinsics.from_fov(args.width, args.height, TRAINING_HFOV_DEG)
    rng = np.random.default_rng(args.seed)
    frames = scene_frames(DEFAULT_SCENES, args.frames, intrinsics, args.seed)
    x, y = sample_pixels(frames, args.pixels, rng)
    model, stats = train_classifier(x, y, args.hidden, args.steps, seed=args.seed)
    meta = {"trained_on": [f"{n} {o}" for n, o in DEFAULT_SCENES], "samples": int(len(y)), **stats}
    path = save_model(model, args.out, meta)
    seg = PixelClassifierSegmenter(PixelClassifierSegmenter.Config(model_path=str(path)))
    preds, trues = [], []
    for f in scene_frames(HELD_OUT_SCENES, max(2, args.frames // 2), intrinsics, args.seed + 1):
        preds.append(seg.segment(f).labels.ravel())
        trues.append(f.ground_truth.labels.ravel())
    iou = per_class_iou(np.concatenate(preds), np.concatenate(trues))
    print(  # noqa: T201 - command output
        f"wrote {path}: {len(y)} pixels, train accuracy {stats['train_accuracy']:.3f}; held-out rows IoU "
        f"background {iou[0]:.3f} fruit {iou[1]:.3f} leaf {iou[2]:.3f} ({time.perf_counter() - t0:.0f} s)"
    )
    return 0
