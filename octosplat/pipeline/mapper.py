"""The mapping half of a run: segment a frame, then map it into occupancy and splats.

One :class:`Mapper` serves the live loop (:mod:`octosplat.pipeline.loop`) and the offline replay
(:mod:`octosplat.pipeline.replay`) alike, so both map a frame in exactly the same way and keep the
same bookkeeping (:class:`MappingLog`). It does not plan, move the camera or write files.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

from octosplat.core.errors import ValidationError
from octosplat.core.types import Frame
from octosplat.pipeline.build import Components
from octosplat.pipeline.timing import ViewpointTiming, cuda_peak_mb, peak_rss_mb

log = logging.getLogger(__name__)

SegmentPolicy = Literal["always", "missing"]
"""``always``: every frame goes through the segmenter (live frames); ``missing``: only frames
that carry no labels (recorded frames keep their recorded segmentation)."""


@dataclass
class MappingLog:
    """What has been mapped so far (plain data only, checkpointed with the run).

    Attributes:
        viewpoints: frames mapped.
        camera_path: [M, 3] world positions (metres) of the mapped frames' cameras.
        timings: one timings.csv row per mapped frame.
        counters: rejected frames, frames without depth, failed motions, empty plans, ...
    """

    viewpoints: int = 0
    camera_path: list[list[float]] = field(default_factory=list)
    timings: list[dict] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)

    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to counter ``key``."""
        self.counters[key] = self.counters.get(key, 0) + n


def set_torch_threads(threads: int | None) -> None:
    """Use ``threads`` intra-op threads in torch (None or 0 keeps torch's default)."""
    if threads:
        import torch

        torch.set_num_threads(int(threads))


class Mapper:
    """Segments frames and maps them into the occupancy map and the splat backbone.

    Args:
        components: the run's parts (segmenter, occupancy, backbone may be None).
        parallel: integrate occupancy and map splats concurrently (the paper's Parallel
            Mapping); False runs them one after the other.
        segment: when to run the segmenter (:data:`SegmentPolicy`).
        threads: torch intra-op threads (None: torch's default).

    Use as a context manager, or call :meth:`close`, to stop its two mapping threads.
    """

    def __init__(
        self,
        components: Components,
        *,
        parallel: bool = True,
        segment: SegmentPolicy = "always",
        threads: int | None = None,
    ) -> None:
        if segment not in ("always", "missing"):
            raise ValidationError("segment", segment, "'always' or 'missing'")
        self.c = components
        self.parallel = bool(parallel)
        self.segment_policy: SegmentPolicy = segment
        set_torch_threads(threads)
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="octosplat-map")

    @classmethod
    def from_config(cls, config: Any, components: Components, segment: SegmentPolicy = "always") -> Mapper:
        """A mapper with the pipeline config's mission settings (parallel mapping, threads)."""
        return cls(
            components,
            parallel=config.mission.parallel_mapping,
            segment=segment,
            threads=config.mission.threads,
        )

    def __enter__(self) -> Mapper:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stop the mapping threads (waits for a running update)."""
        self._pool.shutdown(wait=True)

    # -- the stages --------------------------------------------------------------------------
    def segment(self, frame: Frame, timing: ViewpointTiming) -> Frame:
        """The frame with the segmenter's labels and confidence (validated)."""
        with timing.phase("segmentation"):
            seg = self.c.segmenter.segment(frame)
            return frame.with_segmentation(seg.labels, seg.confidence)

    def map(self, frame: Frame, timing: ViewpointTiming) -> None:
        """Integrate occupancy and map splats (``add_frame`` then ``optimize`` with the backbone's
        own iteration count), concurrently when ``parallel``."""

        def occupancy() -> Any:
            t0 = time.perf_counter()
            stats = self.c.occupancy.integrate(frame)
            timing.seconds["occupancy_mapping"] = time.perf_counter() - t0
            return stats

        def splats() -> Any:
            t0 = time.perf_counter()
            added = self.c.backbone.add_frame(frame)
            stats = self.c.backbone.optimize()
            timing.seconds["splat_mapping"] = time.perf_counter() - t0
            return added, stats

        with timing.phase("mapping"):
            if self.c.backbone is None:
                occupancy()
            elif self.parallel:
                futures = [self._pool.submit(occupancy), self._pool.submit(splats)]
                for f in futures:
                    f.result()
            else:
                occupancy()
                splats()

    def process(self, frame: Frame, record: MappingLog, timing: ViewpointTiming) -> Frame | None:
        """Segment (per the policy) and map one frame, and log it in ``record``.

        Returns:
            The mapped (segmented) frame, or None when the segmented frame failed validation
            (counted as ``rejected_frames``; nothing was mapped).
        """
        if self.segment_policy == "always" or frame.labels is None:
            try:
                frame = self.segment(frame, timing)
            except ValidationError as e:
                record.count("rejected_frames")
                log.warning("frame rejected: %s", e)
                return None
        if not frame.valid_depth_mask().any():
            record.count("frames_without_depth")
        self.map(frame, timing)
        record.viewpoints += 1
        record.camera_path.append(list(map(float, frame.camera_center)))
        timing.num_gaussians = self.c.backbone.num_gaussians if self.c.backbone is not None else 0
        timing.rss_mb = peak_rss_mb()
        timing.cuda_mb = cuda_peak_mb()
        record.timings.append(timing.row())
        return frame
