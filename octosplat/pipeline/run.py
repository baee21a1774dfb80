"""A run folder: resolved config, checkpoints, recorded bag, and the outputs of a finished run.

Folder layout: ``config.yaml`` (resolved), ``checkpoints/`` (latest run state), ``metrics.json``,
``timings.csv``, ``gaussians.ply``, ``fruit_points.ply``, ``fruits.csv``, ``report.md`` + PNGs.
A mission over rows has no top-level ``gaussians.ply``: each row's submap is in
``rows/row_<K>/`` (``gaussians.ply``, ``backbone.ckpt``), metrics.json has a ``rows`` section
beside the totals and fruits.csv a ``row`` column. Every file is written atomically, so a crash
never leaves a half-written one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from octosplat.config import dump_config, load_config
from octosplat.core.errors import ConfigError, ValidationError
from octosplat.io.atomic import write_csv, write_json, write_text
from octosplat.io.checkpoint import CheckpointDir
from octosplat.pipeline.build import Components, build_components
from octosplat.pipeline.evaluate import Evaluation, evaluate, evaluate_rows
from octosplat.pipeline.loop import ActiveLoop, LoopState
from octosplat.pipeline.mapper import MappingLog
from octosplat.pipeline.provenance import provenance
from octosplat.pipeline.timing import PHASES, peak_rss_mb, summarize

log = logging.getLogger(__name__)

CONFIG_FILE = "config.yaml"
CHECKPOINTS = "checkpoints"


def _torch_rng() -> Any:
    import torch

    return torch.get_rng_state()


def _set_torch_rng(state: Any) -> None:
    import torch

    torch.set_rng_state(state)


class RunFolder:
    """Owns a run folder and everything written into it."""

    def __init__(self, out_dir: str | Path) -> None:
        self.dir = Path(out_dir)
        self.checkpoints = CheckpointDir(self.dir / CHECKPOINTS, keep=1)
        self.recorder: Any = None

    # -- start / resume --------------------------------------------------------------------
    def start(self, config: Any) -> None:
        """Create the folder and save the resolved config (refuses a folder holding a run)."""
        if (self.dir / CONFIG_FILE).exists():
            raise ValidationError(
                "--out", str(self.dir), "a new folder (this one holds a run; use --resume to continue it)"
            )
        self.dir.mkdir(parents=True, exist_ok=True)
        write_text(self.dir / CONFIG_FILE, yaml.safe_dump(dump_config(config), sort_keys=False))

    def load_config(self, overrides: list[str] | None = None) -> Any:
        """The config the run was started with."""
        path = self.dir / CONFIG_FILE
        if not path.exists():
            raise ConfigError([f"{self.dir}: not a run folder (no {CONFIG_FILE})"])
        return load_config(path, overrides)

    def open_recorder(self, path: str | Path | None, resumed: bool) -> None:
        """Start recording observations to a rosbag2/MCAP bag (a resumed run starts a new one)."""
        if path is None:
            return
        from octosplat.io.bag import BagRecorder

        p = Path(path)
        if resumed:
            n = 1
            while (p.parent / f"{p.name}.resume{n}").exists():
                n += 1
            p = p.parent / f"{p.name}.resume{n}"
        self.recorder = BagRecorder(p)
        log.info("recording observations to %s", p)

    def close(self) -> None:
        """Close the recorder (the bag is complete after this)."""
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None

    # -- checkpoints ---------------------------------------------------------------------------
    def checkpoint(self, mapper: ActiveLoop) -> None:
        """Save the whole run state atomically (loop, every component, RNG)."""
        state = {
            "loop": mapper.state.as_tree(),
            "components": {k: v.state_dict() for k, v in mapper.c.stateful().items()},
            "torch_rng": _torch_rng(),
        }
        self.checkpoints.save(
            state, step=mapper.state.viewpoints, meta={"viewpoints": mapper.state.viewpoints}
        )

    def restore(self, mapper: ActiveLoop) -> bool:
        """Load the latest checkpoint into ``mapper``; False when there is none."""
        loaded = self.checkpoints.load_latest()
        if loaded is None:
            return False
        state, step = loaded
        mapper.state = LoopState.from_tree(state["loop"])
        parts = mapper.c.stateful()
        for name, part_state in state["components"].items():
            if name in parts:
                parts[name].load_state_dict(part_state)
        _set_torch_rng(state["torch_rng"])
        log.info("resumed %s at viewpoint %d", self.dir, step)
        return True

    # -- outputs -------------------------------------------------------------------------------
    def write_outputs(
        self, config: Any, c: Components, loop: MappingLog, ev: Evaluation, wall_s: float
    ) -> dict:
        """metrics.json, timings.csv, PLYs, fruits.csv and report.md; returns the metrics."""
        from octosplat.eval.phenotyping import FRUITS_CSV_FIELDS
        from octosplat.splat.export import write_point_cloud_ply

        rows = loop.timings
        per_vp = summarize(rows)
        metrics = dict(ev.metrics)
        metrics["peak_memory_mb"] = round(peak_rss_mb(), 1)
        metrics["seconds_per_viewpoint"] = {k: round(v, 4) for k, v in per_vp.items()}
        metrics["viewpoints"] = loop.viewpoints
        from octosplat.eval.coverage import coverage_curve, viewpoints_to_coverage

        metrics["coverage_curve"] = coverage_curve(rows)  # None without eval.coverage_curve
        metrics["viewpoints_to_coverage"] = (
            None if metrics["coverage_curve"] is None else viewpoints_to_coverage(metrics["coverage_curve"])
        )
        metrics["wall_seconds"] = round(wall_s, 2)
        metrics["provenance"] = provenance(config)
        metrics.update(
            {k: loop.counters.get(k, 0) for k in ("rejected_frames", "failed_motions", "empty_plans")}
        )
        metrics["frames_without_depth"] = loop.counters.get("frames_without_depth", 0)
        metrics["frames_dropped"] = loop.frames_dropped
        from octosplat.transport.products import transport_counters

        metrics["transport"] = transport_counters(c.transport)
        if metrics["transport"].get("frames_dropped") or metrics["transport"].get("rejected"):
            log.warning("transport dropped or rejected frames: %s", metrics["transport"])
        else:
            log.info("transport: %s", metrics["transport"])
        cuda = [r["cuda_peak_mb"] for r in rows if r.get("cuda_peak_mb") is not None]
        metrics["cuda_peak_memory_mb"] = max(cuda) if cuda else None
        if ev.rows:
            metrics["rows"] = {str(r): _row_metrics(r, e, rows) for r, e in ev.rows.items()}
        write_json(self.dir / "metrics.json", metrics)
        if rows:
            write_csv(self.dir / "timings.csv", rows)
        if c.backbone is not None and config.output.gaussians_ply and not ev.rows:
            c.backbone.export_ply(self.dir / "gaussians.ply")
        write_point_cloud_ply(self.dir / "fruit_points.ply", ev.fruit_points)
        fields = ("row", *FRUITS_CSV_FIELDS) if ev.rows else FRUITS_CSV_FIELDS
        write_csv(self.dir / "fruits.csv", ev.fruit_table(), fields)
        if config.output.report:
            self._report(config, c, loop, ev, metrics, per_vp)
        from octosplat.transport.products import publish_run_products

        publish_run_products(c.transport, ev.fruit_table(), ev.fruit_points, metrics)
        return metrics

    def _report(
        self, config: Any, c: Components, loop: MappingLog, ev: Evaluation, metrics: dict, per_vp: dict
    ) -> None:
        from octosplat.eval.report import view_panel, write_report

        if ev.map_points is not None:
            pts, labels = ev.map_points, ev.map_labels
        elif c.backbone is not None and c.backbone.num_gaussians:
            from octosplat.pipeline.loop import gaussian_class_probs

            pts = c.backbone.points()
            labels = gaussian_class_probs(c.backbone).argmax(axis=1)
        else:
            pts = np.asarray(c.occupancy.occupied_points(), dtype=np.float64)
            labels = None
        if len(pts) > 200_000:
            keep = np.random.default_rng(0).choice(len(pts), 200_000, replace=False)
            pts = pts[keep]
            labels = labels[keep] if labels is not None else None
        recon = {k: metrics.get(k) for k in ("chamfer_m", "precision", "recall", "f1")}
        views = {k: metrics.get(k) for k in ("psnr", "ssim", "depth_l1_m", "miou")}
        pheno = {
            k: metrics.get(k) for k in ("fruit_count", "gt_fruit_count", "count_accuracy", "volume_accuracy")
        }
        runtime = {p: per_vp[p] for p in PHASES if p not in ("occupancy_mapping", "splat_mapping")}
        summary = {
            "scene": config.scene.type,
            "backbone": "none (occupancy only)" if c.backbone is None else c.backbone.name,
            "mixins": ", ".join(c.backbone.mixin_names) if c.backbone is not None else "-",
            **({"rows": ", ".join(str(r) for r in ev.rows)} if ev.rows else {}),
            "occupancy": f"{config.occupancy.type} @ {getattr(config.occupancy, 'resolution', '?')} m",
            "segmenter": config.segmenter.type,
            "viewpoints": loop.viewpoints,
            "gaussians": metrics.get("num_gaussians"),
            "peak memory (MB)": metrics.get("peak_memory_mb"),
            "wall time (s)": metrics.get("wall_seconds"),
        }
        notes = [f"{k}: {loop.counters[k]}" for k in sorted(loop.counters) if loop.counters[k]]
        write_report(
            self.dir,
            title="OctoSplat run",
            summary=summary,
            metrics={"reconstruction": recon, "novel views": views, "phenotyping": pheno},
            views=[view_panel(name, r, ref, vm) for name, r, ref, vm in ev.views[:4]],
            map_points=pts,
            map_labels=labels,
            camera_path=np.asarray(loop.camera_path, dtype=np.float64).reshape(-1, 3),
            runtime=runtime,
            runtime_unit="s / viewpoint",
            runtime_total=per_vp["total"],
            fruits=ev.phenotyping.rows(),
            notes=notes,
        )


def run(
    config: Any | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
    record: str | None = None,
    progress: bool | None = None,
    stop_after: int | None = None,
    observers: Sequence[Callable[[ActiveLoop, Any, Any], None]] = (),
) -> dict:
    """Run the active-mapping mission and write its folder; returns the metrics.

    Args:
        config: the validated pipeline config (ignored when ``resume``: the folder's is used).
        out_dir: the run folder (default ``config.output.dir``).
        resume: continue the run in ``out_dir`` from its latest checkpoint.
        record: bag path to record observations to (default ``config.output.record``).
        progress: show a progress bar (default: ``config.output.progress`` on a terminal).
        stop_after: stop after this many viewpoints without writing outputs (for tests of
            crash recovery; the checkpoint stays).
        observers: called after every viewpoint, once it is checkpointed, with
            ``(loop, frame, timing)`` (e.g. :class:`octosplat.view.observer.ViewerObserver`).
    """
    if resume:
        if out_dir is None:
            raise ValidationError("--resume", None, "the run folder to continue")
        folder = RunFolder(out_dir)
        config = folder.load_config()
    else:
        if config is None:
            raise ValidationError("config", None, "a pipeline config")
        folder = RunFolder(out_dir or config.output.dir)
        folder.start(config)
    c = build_components(config, folder.dir)
    try:  # the transport's sessions and threads end with the run, whatever happens
        return _run_built(config, c, folder, resume, record, progress, stop_after, tuple(observers))
    finally:
        c.transport.close()


def _run_built(
    config: Any,
    c: Components,
    folder: RunFolder,
    resume: bool,
    record: str | None,
    progress: bool | None,
    stop_after: int | None,
    observers: tuple = (),
) -> dict:
    bar = _progress(config, progress)
    taken = [0]

    def on_viewpoint(mapper: ActiveLoop, frame: Any, timing: Any) -> None:
        if folder.recorder is not None:
            folder.recorder.write(frame)
        if config.output.checkpoint:
            folder.checkpoint(mapper)
        for observe in observers:
            observe(mapper, frame, timing)
        taken[0] += 1
        if stop_after is not None and taken[0] >= stop_after:
            raise _Stop()

    mapper = ActiveLoop(config, c, on_viewpoint=on_viewpoint, progress=bar)
    resumed = resume and folder.restore(mapper)
    folder.open_recorder(record or config.output.record, resumed)
    t0 = time.perf_counter()
    try:
        if bar is not None:
            bar.start(mapper)
        mapper.run()
    except _Stop:
        return {}
    finally:
        if bar is not None:
            bar.stop()
        folder.close()
    if mapper.rows is not None:
        ev = evaluate_rows(config, c, mapper.rows, mapper.submaps)
    else:
        ev = evaluate(config, c)
    wall = time.perf_counter() - t0
    metrics = folder.write_outputs(config, c, mapper.state, ev, wall)
    return metrics


def _row_metrics(row: int, ev: Evaluation, timings: list[dict]) -> dict:
    """metrics.json's section of one row: its evaluation, viewpoints, seconds per viewpoint and
    the peak memory by the end of the row."""
    own = [t for t in timings if t.get("row") == row]
    out = dict(ev.metrics)
    out["viewpoints"] = len(own)
    out["seconds_per_viewpoint"] = {k: round(v, 4) for k, v in summarize(own).items()}
    out["peak_memory_mb"] = max((float(t["rss_mb"]) for t in own), default=None)
    return out


class _Stop(Exception):
    """Raised to end a run early after a checkpoint (crash-recovery tests)."""


def _progress(config: Any, progress: bool | None) -> Any:
    import sys

    show = config.output.progress if progress is None else progress
    if not show or (progress is None and not sys.stderr.isatty()):
        return None
    from octosplat.pipeline.progress import ProgressBar

    return ProgressBar()
