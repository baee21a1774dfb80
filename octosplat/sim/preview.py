"""``octosplat sim preview``: PNGs of RGB, depth, semantics and confidence of a simulated scene
from a few poses (an overview, the camera at each base waypoint, held-out novel views), so that
a person can look at a scene. :func:`preview` is the reusable part; the command wraps it.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image

from octosplat.core.geometry import look_at
from octosplat.core.interfaces import BuildContext, Segmenter
from octosplat.core.types import CameraIntrinsics, Frame

log = logging.getLogger(__name__)

PALETTE = np.array([[60, 60, 60], [230, 40, 40], [40, 200, 60]], np.uint8)
"""Display colour per semantic class: background grey, fruit red, leaf green."""


def turbo(x: np.ndarray) -> np.ndarray:
    """[..., 3] uint8 colours of values ``x`` in [0, 1] (polynomial fit of the Turbo colour map)."""
    x = np.clip(x, 0.0, 1.0)[..., None]
    c = np.array(
        [
            [0.13572138, 0.09140261, 0.10667330],
            [4.61539260, 2.19418839, 12.64194608],
            [-42.66032258, 4.84296658, -60.58204836],
            [132.13108234, -14.18503333, 110.36276771],
            [-152.94239396, 4.27729857, -89.90310912],
            [59.28637943, 2.82956604, 27.34824973],
        ]
    )
    rgb = sum(c[k] * x**k for k in range(6))
    return (np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)


def depth_image(depth: np.ndarray, max_depth: float = 2.0) -> np.ndarray:
    """[H, W, 3] uint8 colour-mapped depth, 0 to ``max_depth`` metres; black where invalid."""
    img = turbo(depth / max_depth)
    img[~(depth > 0)] = 0
    return img


def preview_poses(scene: Any, n_poses: int) -> list[np.ndarray]:
    """An overview of the row, the camera about where the arm holds it at each base waypoint,
    then held-out novel views: the first ``n_poses`` of these."""
    prior = scene.row_prior()
    mid = 0.5 * (prior.start + prior.end)
    eye = mid + [-1.0, -(prior.half_width + 1.4), 1.7]
    poses = [look_at(eye, mid + [0.0, 0.0, 0.45 * prior.plant_height])]
    for T in scene.base_waypoints():
        left = T[:3, 1]  # base y points towards the row
        eye = T[:3, 3] + 0.3 * left + [0.0, 0.0, 0.3]
        target = np.array([eye[0], prior.start[1], 0.6 * prior.plant_height])
        poses.append(look_at(eye, target))
    if n_poses > len(poses):
        poses += scene.novel_view_poses(n_poses - len(poses), seed=0)
    return poses[:n_poses]


def preview(
    scene: Any,
    intrinsics: CameraIntrinsics,
    out_dir: Path | str,
    n_poses: int = 6,
    segmenter: Segmenter | None = None,
) -> list[Path]:
    """Render ``n_poses`` views of ``scene`` and write ``NN_{rgb,depth,semantics,confidence,gt}.png``
    and a 2x2 ``NN_sheet.png`` per view into ``out_dir``.

    Args:
        scene: a simulated scene (``observe``, ``base_waypoints``, ``row_prior``, ``novel_view_poses``).
        intrinsics: the camera.
        out_dir: the folder to write (created).
        n_poses: number of views.
        segmenter: fills semantics and confidence; None shows the ground-truth labels with confidence 1.

    Returns:
        The written files.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for i, T in enumerate(preview_poses(scene, n_poses)):
        frame: Frame = scene.observe(intrinsics, T)
        gt = frame.ground_truth
        if segmenter is not None:
            seg = segmenter.segment(frame)
            labels, conf = seg.labels, seg.confidence
        else:
            labels, conf = gt.labels, np.ones(gt.labels.shape, np.float32)
        images = {
            "rgb": frame.rgb,
            "depth": depth_image(frame.depth),
            "semantics": PALETTE[labels],
            "confidence": np.repeat((np.clip(conf, 0, 1) * 255).astype(np.uint8)[..., None], 3, axis=2),
            "gt": PALETTE[gt.labels],
        }
        for key, img in images.items():
            path = out / f"{i:02d}_{key}.png"
            Image.fromarray(img).save(path)
            written.append(path)
        sheet = np.concatenate(
            [
                np.concatenate([images["rgb"], images["depth"]], axis=1),
                np.concatenate([images["semantics"], images["confidence"]], axis=1),
            ]
        )
        path = out / f"{i:02d}_sheet.png"
        Image.fromarray(sheet).save(path)
        written.append(path)
        frac = [float((gt.labels == c).mean()) for c in range(3)]
        log.info(
            "view %d: background %.2f fruit %.3f leaf %.3f valid depth %.2f",
            i,
            *frac,
            float(frame.valid_depth_mask().mean()),
        )
    return written


# ----------------------------------------------------------------------------- command


def _set_option(options: dict, assignment: str) -> None:
    key, sep, value = assignment.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--set expects key=value, got {assignment!r}")
    node = options
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = yaml.safe_load(value)


def _resolve(config: str, sets: list[str]) -> tuple[dict, dict | None, dict]:
    """(scene options with ``type``, segmenter options or None, camera options) from a pipeline
    YAML file or a scene name."""
    path = Path(config)
    camera: dict = {}
    segmenter = None
    if path.suffix in (".yaml", ".yml") or path.is_file():
        data = yaml.safe_load(path.read_text()) or {}
        scene = dict(data.get("scene") or {})
        if "type" not in scene:
            raise ValueError(f"{path}: no scene.type in the pipeline config")
        segmenter = data.get("segmenter")
        camera = dict(data.get("camera") or {})
    else:
        scene = {"type": config}
    for s in sets or []:
        _set_option(scene, s)
    return scene, segmenter, camera


def run_preview(args: argparse.Namespace) -> int:
    """The ``octosplat sim preview`` command."""
    from octosplat.core.errors import OctoSplatError
    from octosplat.plugins import get_registry
    from octosplat.sim.scenes import default_intrinsics

    try:
        scene_opts, seg_opts, camera = _resolve(args.config, args.set)
        registry = get_registry()
        cls = registry.get("scene", scene_opts["type"])
        scene = cls(cls.Config(**scene_opts))
        width = args.width or int(camera.get("width", 640))
        height = args.height or int(camera.get("height", 480))
        intrinsics = default_intrinsics(width, height)
        segmenter = None
        name = args.segmenter or (seg_opts or {}).get("type")
        if name and name != "none":
            seg_cls = registry.get("segmenter", name)
            opts = dict(seg_opts or {}) if (seg_opts or {}).get("type") == name else {"type": name}
            segmenter = seg_cls(
                seg_cls.Config(**opts), BuildContext(intrinsics=intrinsics, shared={"scene": scene})
            )
        files = preview(scene, intrinsics, args.out, args.poses, segmenter)
    except (OctoSplatError, ValueError, OSError) as e:
        log.error("sim preview: %s", e)
        print(f"error: {e}")  # noqa: T201 - command output
        return 2
    print(f"wrote {len(files)} images to {args.out}")  # noqa: T201 - command output
    return 0


def add_commands(subparsers: Any) -> None:
    """Add ``octosplat sim preview`` to the CLI."""
    sim = subparsers.add_parser("sim", help="the embedded greenhouse simulator")
    sub = sim.add_subparsers(dest="sim_command", required=True)
    p = sub.add_parser("preview", help="write PNGs of RGB, depth, semantics and confidence of a scene")
    p.add_argument(
        "config", help="a pipeline YAML with a scene: section, or a scene name (greenhouse, lab, ...)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--poses", type=int, default=6, help="number of views (default 6)")
    p.add_argument("--width", type=int, default=None, help="image width (default 640)")
    p.add_argument("--height", type=int, default=None, help="image height (default 480)")
    p.add_argument(
        "--segmenter", default=None, help="segmenter for semantics/confidence ('none': ground truth)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scene option, e.g. row=5 or depth_noise.enabled=false (repeatable)",
    )
    p.set_defaults(func=run_preview)
