"""A finished (or stopped) run folder as a :class:`~octosplat.view.snapshot.MapSnapshot`.

Reads what ``octosplat run`` wrote: ``config.yaml``, ``gaussians.ply``, ``fruits.csv``,
``fruit_points.ply``, ``timings.csv`` and the latest checkpoint (occupancy map, backbone class
rule, camera path, last pose and the viewpoints still queued). It only reads: nothing in the
folder is created, changed or removed.
"""

from __future__ import annotations

import csv
import json
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.core.errors import ConfigError, ValidationError
from octosplat.core.interfaces import BuildContext
from octosplat.view.snapshot import (
    FruitLayer,
    MapSnapshot,
    camera_shape,
    gaussians_from_ply,
    map_layers,
    poses,
    to_numpy,
)

log = logging.getLogger(__name__)

_CKPT = re.compile(r"^ckpt-(\d+)\.ckpt$")


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest checkpoint file of ``folder/checkpoints`` (its ``latest.json`` first), read-only."""
    ckpts = folder / "checkpoints"
    if not ckpts.is_dir():
        return None
    try:
        named = ckpts / str(json.loads((ckpts / "latest.json").read_text())["file"])
        if named.is_file():
            return named
    except (OSError, ValueError, KeyError, TypeError):
        pass
    found = sorted((int(m.group(1)), p) for p in ckpts.iterdir() if (m := _CKPT.match(p.name)))
    return found[-1][1] if found else None


def read_fruits_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """([F] ids, [F, 3] centroids in metres, [F] volumes in cubic metres) of a ``fruits.csv``."""
    if not path.is_file():
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    try:
        ids = np.array([int(r["id"]) for r in rows], dtype=np.int64)
        cen = np.array([[float(r[f"centroid_{a}"]) for a in "xyz"] for r in rows]).reshape(-1, 3)
        vol = np.array([float(r["volume"]) for r in rows], dtype=np.float64)
    except (KeyError, ValueError) as e:
        raise ValidationError(str(path), f"a row without a number in {e}", "fruits.csv columns") from e
    return ids, cen, vol


def timing_caption(path: Path) -> str:
    """``N viewpoints, median X s/viewpoint`` from a ``timings.csv`` (empty without one)."""
    if not path.is_file():
        return ""
    with path.open(newline="", encoding="utf-8") as f:
        totals = [float(r["total_s"]) for r in csv.DictReader(f) if r.get("total_s")]
    if not totals:
        return ""
    return f"{len(totals)} viewpoints, median {float(np.median(totals)):.2f} s/viewpoint"


def _build(kind: str, section: Any, config: Any, registry: Any) -> Any:
    context = BuildContext(pipeline=config, intrinsics=config.camera.intrinsics(), registry=registry)
    return registry.build(kind, section, context)


def load_run(folder: str | Path) -> MapSnapshot:
    """The map state a run folder holds, for the viewer.

    Raises:
        ConfigError: when ``folder`` is not a run folder (no ``config.yaml``).
        ValidationError: for a malformed ``fruits.csv``.
    """
    from octosplat.config import load_config
    from octosplat.io.checkpoint import load_checkpoint
    from octosplat.pipeline.loop import LoopState
    from octosplat.plugins import get_registry
    from octosplat.splat.export import read_gaussian_ply, read_point_cloud_ply

    d = Path(folder)
    if not (d / "config.yaml").is_file():
        raise ConfigError([f"{d}: not a run folder (no config.yaml)"])
    config = load_config(d / "config.yaml")
    registry = get_registry()
    fov, aspect = camera_shape(config.camera.intrinsics())
    snap = MapSnapshot(fov_y=fov, aspect=aspect)
    ckpt = latest_checkpoint(d)
    state = None if ckpt is None else load_checkpoint(ckpt)
    labels = None
    if state is not None:
        parts = state["components"]
        occupancy = _build("occupancy", config.occupancy, config, registry)
        occupancy.load_state_dict(parts["occupancy"])
        backbone = None
        if config.backbone is not None and "backbone" in parts:
            backbone = _build("backbone", config.backbone, config, registry)
            backbone.load_state_dict(parts["backbone"])
            labels = to_numpy(backbone.class_labels())
        layers = map_layers(occupancy, None)
        for k, v in layers.items():
            if k != "gaussians":
                setattr(snap, k, v)
        loop = LoopState.from_tree(state["loop"])
        snap.viewpoints = loop.viewpoints
        snap.camera_path = np.asarray(loop.camera_path, dtype=np.float64).reshape(-1, 3)
        snap.camera_poses = poses([loop.current] if loop.current is not None else [])
        snap.plan = poses(list(loop.queue))
    else:
        log.warning("%s has no checkpoint: no occupancy map, frontiers or camera path to show", d)
    if (d / "gaussians.ply").is_file():
        snap.gaussians = gaussians_from_ply(read_gaussian_ply(d / "gaussians.ply"), labels)
    ids, centroids, volumes = read_fruits_csv(d / "fruits.csv")
    points = read_point_cloud_ply(d / "fruit_points.ply")[0] if (d / "fruit_points.ply").is_file() else None
    snap.fruits = FruitLayer(ids, centroids, volumes, np.zeros((0, 3)) if points is None else points)
    parts_of_caption = [f"run {d.name}", timing_caption(d / "timings.csv")]
    snap.caption = ", ".join(p for p in parts_of_caption if p)
    return snap
