"""A mission over crop rows (``mission.rows``): which base waypoints belong to which row, and each
row's splats as a submap of its own.

A row's submap is a backbone of its own (its own Gaussian store and keyframes), built fresh when
the robot enters the row, saved to ``rows/row_<K>/`` of the run folder when it leaves and dropped
from memory then, so memory does not grow with the rows; the occupancy map stays one, global.
A killed run resumes in the row it was in (``octosplat run --resume``): the rows it had left are in
the run folder, the current row's backbone is in the run's checkpoint (a row left again on resume
is saved again, with the same content). Nothing here plans, maps or evaluates.
"""

from __future__ import annotations

import gc
import logging
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import MultiRowScene, Scene, SplatBackbone
from octosplat.io.checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint

log = logging.getLogger(__name__)

ROWS_DIR = "rows"
"""Folder of the run folder that holds one ``row_<K>`` folder per mapped row."""
SUBMAP_STATE = "backbone.ckpt"
"""A row folder's backbone state (:mod:`octosplat.io.checkpoint`), written when the row is left."""
SUBMAP_PLY = "gaussians.ply"
"""A row folder's Gaussians (standard 3DGS .ply), written with ``output.gaussians_ply``."""


def row_folder(run_dir: str | Path, row: int) -> Path:
    """``<run_dir>/rows/row_<row>``."""
    return Path(run_dir) / ROWS_DIR / f"row_{int(row)}"


def selected_waypoints(waypoints: Sequence[np.ndarray], wanted: Sequence[int] | None) -> list[np.ndarray]:
    """The waypoints ``mission.waypoints`` picks (all of them for None).

    Raises:
        ValidationError: naming ``mission.waypoints`` and the indices out of range.
    """
    if wanted is None:
        return list(waypoints)
    bad = [i for i in wanted if not 0 <= i < len(waypoints)]
    if bad:
        raise ValidationError(
            "mission.waypoints", bad, f"indices in [0, {len(waypoints) - 1}] of the scene's waypoints"
        )
    return [waypoints[i] for i in wanted]


@dataclass(frozen=True)
class MissionRows:
    """The rows of a mission and their base waypoints, in visiting order.

    Attributes:
        rows: row numbers, in the order the robot maps them.
        scenes: each row's scene (:meth:`MultiRowScene.row_scene`), by row number.
        waypoints: base poses [4, 4], row after row.
        waypoint_rows: the row of each waypoint.
    """

    rows: list[int]
    scenes: dict[int, Scene]
    waypoints: list[np.ndarray]
    waypoint_rows: list[int]


def mission_rows(config: Any, scene: Scene) -> MissionRows:
    """The rows ``config.mission.rows`` names in ``scene``, each with the waypoints
    ``mission.waypoints`` picks of its own (from that row's prior).

    Raises:
        ValidationError: naming ``mission.rows`` and the value when the scene has no crop rows or
            not these, or when the run has no splat backbone to keep submaps of.
    """
    rows = list(config.mission.rows)
    if not isinstance(scene, MultiRowScene):
        raise ValidationError(
            "mission.rows",
            rows,
            f"null for scene type {config.scene.type!r} ({type(scene).__name__}), which has no crop rows "
            "(it is not a MultiRowScene)",
        )
    known = list(scene.row_ids())
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise ValidationError(
            "mission.rows", unknown, f"rows of the scene, {known} (scene.rows places the rows)"
        )
    if config.backbone is None:
        raise ValidationError(
            "mission.rows", rows, "null without a splat backbone (each row's submap is a backbone)"
        )
    scenes = {r: scene.row_scene(r) for r in rows}
    waypoints: list[np.ndarray] = []
    owners: list[int] = []
    for r in rows:
        own = selected_waypoints(scenes[r].base_waypoints(), config.mission.waypoints)
        waypoints += own
        owners += [r] * len(own)
    return MissionRows(rows, scenes, waypoints, owners)


def fresh_backbone(config: Any, components: Any) -> SplatBackbone:
    """A new, empty backbone of the run's ``backbone`` config, built through the registry with the
    run's build context (as the run's first one was)."""
    context = components.context
    return context.registry.build("backbone", config.backbone, context)


class RowSubmaps:
    """The submaps of the rows a mission has left, in ``<run_dir>/rows/row_<K>/``.

    Args:
        run_dir: the run folder.
        ply: also write each row's ``gaussians.ply``.
    """

    def __init__(self, run_dir: str | Path, ply: bool = True) -> None:
        if run_dir is None:
            raise ValidationError("out_dir", None, "a run folder to keep the rows' submaps in")
        self.dir = Path(run_dir)
        self.ply = bool(ply)

    def save(self, row: int, backbone: SplatBackbone, meta: dict | None = None) -> Path:
        """Write row ``row``'s backbone: its state (``backbone.ckpt``) and, with ``ply``, its
        ``gaussians.ply``; both atomically, the state last. Returns the row's folder."""
        folder = row_folder(self.dir, row)
        folder.mkdir(parents=True, exist_ok=True)
        if self.ply:
            backbone.export_ply(folder / SUBMAP_PLY)
        info = {"row": int(row), "num_gaussians": int(backbone.num_gaussians), **(meta or {})}
        save_checkpoint(folder / SUBMAP_STATE, backbone.state_dict(), meta=info)
        return folder

    def saved(self) -> list[int]:
        """Rows whose submap state is in the run folder, ascending."""
        root = self.dir / ROWS_DIR
        if not root.is_dir():
            return []
        out = []
        for p in root.glob(f"row_*/{SUBMAP_STATE}"):
            out.append(int(read_checkpoint_meta(p)["row"]))
        return sorted(out)

    def meta(self, row: int) -> dict:
        """What :meth:`save` stored beside row ``row``'s state (row, num_gaussians, ...)."""
        return read_checkpoint_meta(row_folder(self.dir, row) / SUBMAP_STATE)

    def load(self, row: int, backbone: SplatBackbone) -> SplatBackbone:
        """Restore row ``row``'s submap into ``backbone`` (a fresh one); returns it.

        Raises:
            CheckpointError: when the row has no complete submap in the run folder.
        """
        backbone.load_state_dict(load_checkpoint(row_folder(self.dir, row) / SUBMAP_STATE))
        return backbone


def release(components: Any) -> None:
    """Drop the components' backbone from memory (the caller puts another in its place).

    Its last reference goes, so it is freed at once; only when something still holds it in a
    reference cycle does a full garbage collection run (a few tenths of a second)."""
    held = weakref.ref(components.backbone)
    components.backbone = None
    if held() is not None:
        gc.collect()
