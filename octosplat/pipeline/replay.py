"""Offline mapping of recorded observations: the paper's protocol for comparing backbones.

Every frame of a rosbag2/MCAP bag (recorded by ``octosplat run --record`` or by another tool
with the standard ROS 2 types) is mapped by the same :class:`~octosplat.pipeline.mapper.Mapper`
the live loop uses — occupancy and splats — without planning. Frames without labels are segmented
with the config's segmenter. With ``bag.sensor_noise: resimulate`` a simulator recording is mapped
under the config's noise condition: colour and depth are drawn again from the recorded ground
truth exactly as the live simulator draws them (and labels too, when ``bag.topics.labels`` is
null), so several conditions are compared on one trajectory. The run folder gets the same outputs
as a live run. With ``bag.holdout_every: N`` every N-th frame is segmented but not mapped, and
the final map is scored at those frames' poses against the frames themselves (metrics.json
``holdout``; see :mod:`octosplat.pipeline.holdout`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import NoiseModelScene
from octosplat.core.types import Frame
from octosplat.pipeline.build import Components, build_components
from octosplat.pipeline.evaluate import evaluate
from octosplat.pipeline.holdout import HoldoutSet, is_held_out
from octosplat.pipeline.mapper import Mapper, MappingLog
from octosplat.pipeline.run import RunFolder
from octosplat.pipeline.timing import ViewpointTiming

log = logging.getLogger(__name__)


def replay(
    bag: str | Path,
    config: Any,
    out_dir: str | Path | None = None,
    on_mapped: Callable[[Components], None] | None = None,
) -> dict:
    """Map every frame of ``bag`` with ``config``'s parts and write the run folder; returns metrics.

    ``on_mapped`` is called with the run's components after the last frame, before evaluation
    (for diagnostics that read the maps).
    """
    from octosplat.io.bag import BagFrameSource

    bag = Path(bag)
    if not bag.exists():
        raise ValidationError("BAG", str(bag), "an existing rosbag2 folder or .mcap file")
    folder = RunFolder(out_dir or config.output.dir)
    folder.start(config)
    c = build_components(config, folder.dir, need_planning=False)
    bc = config.bag
    source = BagFrameSource(
        bag,
        bc.topics,
        sync_tolerance=bc.sync_tolerance,
        pose_source=bc.pose_source,
        camera_frame_is_optical=bc.camera_frame_is_optical,
        intrinsics=c.intrinsics,
    )
    resimulate = bc.sensor_noise == "resimulate"
    if resimulate and not isinstance(c.scene, NoiseModelScene):
        raise ValidationError(
            "bag.sensor_noise",
            "resimulate",
            f"a scene with a sensor noise model (scene.type is {config.scene.type!r})",
        )
    record = MappingLog()
    holdout = HoldoutSet()
    every = bc.holdout_every
    is_held_out(0, every)  # validates the setting before any frame is read
    t0 = time.perf_counter()
    with Mapper.from_config(config, c, segment="missing") as mapper:
        for index, frame in enumerate(source):
            if resimulate:
                try:
                    frame = _resimulated(c.scene, frame, keep_labels=bc.topics.labels is not None)
                except ValidationError as e:
                    record.count("rejected_frames")
                    log.warning("frame %d not resimulated: %s", frame.frame_id, e)
                    continue
            timing = ViewpointTiming(index=record.viewpoints, waypoint=-1)
            if is_held_out(index, every):
                _hold_out(mapper, frame, holdout, record, timing)
                continue
            mapper.process(frame, record, timing)
    stats = source.stats
    record.count("rejected_frames", int(getattr(stats, "total_skipped", 0)))
    if record.viewpoints == 0:
        log.warning("no frame of %s could be replayed (%s)", bag, stats)
    if on_mapped is not None:
        on_mapped(c)
    ev = evaluate(config, c)
    if every:
        ev.metrics["holdout_frames"] = len(holdout)
        ev.metrics["holdout"] = holdout.evaluate(c.backbone, config.eval.views)
    return folder.write_outputs(config, c, record, ev, time.perf_counter() - t0)


def _hold_out(mapper: Mapper, frame: Frame, holdout: HoldoutSet, record: MappingLog, timing: Any) -> None:
    """Segment ``frame`` if it has no labels and keep it as a held-out reference (never mapped)."""
    if frame.labels is None:
        try:
            frame = mapper.segment(frame, timing)
        except ValidationError as e:
            record.count("rejected_frames")
            log.warning("held-out frame %d rejected: %s", frame.frame_id, e)
            return
    holdout.add(frame)


def _resimulated(scene: NoiseModelScene, frame: Frame, keep_labels: bool) -> Frame:
    """The frame with the scene's sensor noise drawn again (recorded labels kept if asked)."""
    fresh = scene.resimulate(frame)
    if keep_labels and frame.labels is not None:
        return fresh.with_segmentation(frame.labels, frame.confidence)
    return fresh
