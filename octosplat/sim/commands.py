"""The ``octosplat sim`` commands' arguments; the simulator is imported only when one runs.

Kept apart from :mod:`octosplat.sim.preview` so that ``octosplat --help`` imports neither numpy nor
the simulator.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_commands(subparsers: Any) -> None:
    """Add ``octosplat sim preview`` to the CLI."""
    sim = subparsers.add_parser("sim", help="the embedded greenhouse simulator")
    sub = sim.add_subparsers(dest="sim_command", required=True)
    p = sub.add_parser("preview", help="write PNGs of RGB, depth, semantics and confidence of a scene")
    p.add_argument(
        "config", help="a pipeline YAML (its scene, camera, segmenter) or a scene name (greenhouse, lab)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--poses", type=int, default=6, help="number of views (default 6)")
    p.add_argument("--width", type=int, default=None, help="image width (default: the config's camera, 640)")
    p.add_argument(
        "--height", type=int, default=None, help="image height (default: the config's camera, 480)"
    )
    p.add_argument(
        "--segmenter", default=None, help="segmenter to show (default: the config's; none: the truth)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override: a pipeline key for a YAML (scene.row=5), a scene option for a scene name (row=5)",
    )
    p.set_defaults(func=_run_preview)


def _run_preview(args: argparse.Namespace) -> int:
    from octosplat.sim.preview import run_preview

    return run_preview(args)
