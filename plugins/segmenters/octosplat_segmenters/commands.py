"""The ``octosplat segmenter train`` command line, without importing the trainer (torch).

The parser is built when the CLI starts; :mod:`octosplat_segmenters.train` is imported only
when the command runs.
"""

from __future__ import annotations

import argparse
from typing import Any


def run_train(args: argparse.Namespace) -> int:
    """Run ``octosplat segmenter train`` (imports the trainer now)."""
    from octosplat_segmenters.train import run_train as train

    return train(args)


def add_commands(subparsers: Any) -> None:
    """Add ``octosplat segmenter train``."""
    seg = subparsers.add_parser("segmenter", help="segmenter tools (pixel-classifier training)")
    sub = seg.add_subparsers(dest="segmenter_command", required=True)
    p = sub.add_parser("train", help="train the pixel_classifier segmenter on simulator frames")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument("--frames", type=int, default=8, help="novel-view frames per training scene (default 8)")
    p.add_argument("--pixels", type=int, default=6000, help="pixels sampled per frame (default 6000)")
    p.add_argument("--steps", type=int, default=600, help="Adam steps (default 600)")
    p.add_argument("--hidden", type=int, default=32, help="hidden units per layer (default 32)")
    p.add_argument("--width", type=int, default=320, help="training image width (default 320)")
    p.add_argument("--height", type=int, default=240, help="training image height (default 240)")
    p.add_argument("--seed", type=int, default=0, help="seed of scenes, sampling and initialisation")
    p.set_defaults(func=run_train)
