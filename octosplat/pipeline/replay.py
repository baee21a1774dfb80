"""Offline mapping of recorded observations: the paper's protocol for comparing backbones.

Every frame of a rosbag2/MCAP bag (recorded by ``octosplat run --record`` or by another tool
with the standard ROS 2 types) is mapped exactly as the live loop maps it — occupancy and
splats — without planning. Frames without labels are segmented with the config's segmenter.
The run folder gets the same outputs as a live run.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from octosplat.core.errors import ValidationError
from octosplat.pipeline.build import build_components
from octosplat.pipeline.evaluate import evaluate
from octosplat.pipeline.loop import ActiveMapper
from octosplat.pipeline.run import RunFolder, _set_threads
from octosplat.pipeline.timing import ViewpointTiming, cuda_peak_mb, peak_rss_mb

log = logging.getLogger(__name__)


def replay(bag: str | Path, config: Any, out_dir: str | Path | None = None) -> dict:
    """Map every frame of ``bag`` with ``config``'s parts and write the run folder; returns metrics."""
    from octosplat.io.bag import BagFrameSource

    bag = Path(bag)
    if not bag.exists():
        raise ValidationError("BAG", str(bag), "an existing rosbag2 folder or .mcap file")
    folder = RunFolder(out_dir or config.output.dir)
    folder.start(config)
    _set_threads(config)
    c = build_components(config, folder.dir, need_planning=False)
    mapper = ActiveMapper.__new__(ActiveMapper)  # the mapping half of the loop, without waypoints
    ActiveMapper._init_offline(mapper, config, c)
    bc = config.bag
    source = BagFrameSource(
        bag,
        bc.topics,
        sync_tolerance=bc.sync_tolerance,
        pose_source=bc.pose_source,
        camera_frame_is_optical=bc.camera_frame_is_optical,
        intrinsics=c.intrinsics,
    )
    s = mapper.state
    t0 = time.perf_counter()
    try:
        for frame in source:
            timing = ViewpointTiming(index=s.viewpoints, waypoint=-1)
            try:
                if frame.labels is None:
                    frame = mapper.segment(frame, timing)
            except ValidationError as e:
                s.count("rejected_frames")
                log.warning("frame rejected: %s", e)
                continue
            mapper.map(frame, timing)
            s.viewpoints += 1
            s.camera_path.append(list(map(float, frame.camera_center)))
            timing.num_gaussians = c.backbone.num_gaussians if c.backbone is not None else 0
            timing.rss_mb = peak_rss_mb()
            timing.cuda_mb = cuda_peak_mb()
            s.timings.append(timing.row())
    finally:
        mapper.close()
    stats = source.stats
    s.counters["rejected_frames"] = s.counters.get("rejected_frames", 0) + int(
        getattr(stats, "total_skipped", 0)
    )
    if s.viewpoints == 0:
        log.warning("no frame of %s could be replayed (%s)", bag, stats)
    ev = evaluate(config, c)
    return folder.write_outputs(config, c, s, ev, time.perf_counter() - t0)
