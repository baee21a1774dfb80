"""``octosplat sim preview``: PNGs of RGB, depth, semantics and confidence of a simulated scene
from a few poses (an overview, the camera at each base waypoint, held-out novel views), so that
a person can look at a scene. :func:`preview` is the reusable part; the command wraps it.
"""

from __future__ import annotations

import argparse
import logging
import sys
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
        raise ValueError(f"--set expects key=value, got {assignment!r}")
    node = options
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = yaml.safe_load(value)


def _from_pipeline(path: str, sets: list[str], registry: Any) -> tuple[Any, CameraIntrinsics, Any]:
    """Scene, camera and segmenter config of a pipeline YAML (``extends`` chain and ``--set``
    overrides resolved by the config loader)."""
    from octosplat.config import load_config

    cfg = load_config(path, sets)
    context = BuildContext(
        pipeline=cfg, intrinsics=cfg.camera.intrinsics(), seed=cfg.mission.seed, registry=registry
    )
    scene = registry.build("scene", cfg.scene, context)
    return scene, cfg.camera.intrinsics(), cfg.segmenter


def _from_name(name: str, sets: list[str], registry: Any) -> tuple[Any, CameraIntrinsics, Any]:
    """A scene by registry name with ``key=value`` scene options, the default camera."""
    from octosplat.sim.scenes import default_intrinsics

    options: dict = {"type": name}
    for s in sets:
        _set_option(options, s)
    cls = registry.get("scene", name)
    return cls(cls.Config(**options)), default_intrinsics(), None


def run_preview(args: argparse.Namespace) -> int:
    """The ``octosplat sim preview`` command."""
    from pydantic import ValidationError as PydanticError

    from octosplat.core.errors import OctoSplatError
    from octosplat.plugins import get_registry

    registry = get_registry()
    try:
        is_file = Path(args.config).suffix in (".yaml", ".yml") or Path(args.config).is_file()
        build = _from_pipeline if is_file else _from_name
        scene, intrinsics, seg_cfg = build(args.config, args.set, registry)
        if args.width or args.height:
            intrinsics = intrinsics.scaled(args.width or intrinsics.width, args.height or intrinsics.height)
        segmenter = None
        if args.segmenter not in (None, "none"):
            cls = registry.get("segmenter", args.segmenter)
            seg_cfg = cls.Config()
        if seg_cfg is not None and args.segmenter != "none":
            context = BuildContext(intrinsics=intrinsics, scene=scene, registry=registry)
            segmenter = registry.build("segmenter", seg_cfg, context)
        files = preview(scene, intrinsics, args.out, args.poses, segmenter)
    except (OctoSplatError, PydanticError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)  # noqa: T201 - command output
        return 2
    print(f"wrote {len(files)} images to {args.out}")  # noqa: T201 - command output
    return 0
