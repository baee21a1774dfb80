"""The mapping half of a run: segment a frame, then map it into occupancy and splats.

One :class:`Mapper` serves the live loop (:mod:`octosplat.pipeline.loop`) and the offline replay
(:mod:`octosplat.pipeline.replay`) alike, so both map a frame in exactly the same way and keep the
same bookkeeping (:class:`MappingLog`). It does not plan, move the camera or write files.

No frame ends a mission: a frame that fails in the segmenter or in either map (any exception, or
a NaN/inf left in a map) is dropped and counted by reason, and neither map keeps any of it (each
map's update is undoable; both are committed together or both rolled back).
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

DROPPED_PREFIX = "frames_dropped/"
"""Counter keys ``frames_dropped/<reason>`` of :class:`MappingLog` (see :attr:`FrameDropped.reason`)."""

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

    @property
    def frames_dropped(self) -> dict[str, int]:
        """Frames dropped while mapping, by reason (:attr:`FrameDropped.reason`), sorted by reason."""
        n = len(DROPPED_PREFIX)
        return {k[n:]: v for k, v in sorted(self.counters.items()) if k.startswith(DROPPED_PREFIX)}


class NonFiniteMapError(FloatingPointError):
    """A map update left NaN or inf in the map.

    Attributes:
        stage: ``occupancy`` or ``splats``.
        fields: the map's fields that hold them (``logodds``, ``means``, ``adam.means``, ...).
    """

    def __init__(self, stage: str, fields: list[str]) -> None:
        self.stage = stage
        self.fields = list(fields)
        super().__init__(f"{stage} update left non-finite values in {self.fields}")


class FrameDropped(Exception):
    """A frame failed in the segmenter or in a map; nothing of it was mapped.

    Attributes:
        stage: where it failed first: ``segmentation``, ``occupancy`` or ``splats``.
        error: the exception it failed with.
        also: the other stages that failed on the same frame.
        reason: ``<stage>.nonfinite`` for NaN/inf left in a map, else ``<stage>.<exception type>``.
        field: the field named by the failure (a :class:`ValidationError`'s field, the
            non-finite map fields), or None.
    """

    def __init__(self, stage: str, error: BaseException, also: list[str] | None = None) -> None:
        self.stage = stage
        self.error = error
        self.also = list(also or [])
        kind = "nonfinite" if isinstance(error, NonFiniteMapError) else type(error).__name__
        self.reason = f"{stage}.{kind}"
        if isinstance(error, ValidationError):
            self.field: str | None = error.field
        elif isinstance(error, NonFiniteMapError):
            self.field = ", ".join(f"{stage}.{f}" for f in error.fields)
        else:
            self.field = None
        text = f"{self.reason}" + (f" (field {self.field})" if self.field else "") + f": {error}"
        if self.also:
            text += f"; also failed: {', '.join(self.also)}"
        super().__init__(text)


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
        self._warned: set[str] = set()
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
        own iteration count), concurrently when ``parallel``; both maps take the frame or neither.

        Each map's update runs as an undoable update (``begin_update``) on its own thread and is
        checked for NaN/inf (``nonfinite_fields``) there. Only when both succeeded are both
        committed; otherwise, after both threads have stopped, both are rolled back.

        Raises:
            FrameDropped: the frame failed in a map (an exception or a non-finite value); both maps
                are bit-identical to their state before the call.
        """
        updates = [("occupancy", self.c.occupancy, self._integrate)]
        if self.c.backbone is not None:
            updates.append(("splats", self.c.backbone, self._map_splats))
        begun: dict[str, bool] = {}

        def run(stage: str, part: Any, update: Any) -> BaseException | None:
            try:
                part.begin_update()
                begun[stage] = True
                update(frame, timing)
                bad = part.nonfinite_fields()
                if bad:
                    raise NonFiniteMapError(stage, bad)
            except Exception as e:  # noqa: BLE001 - any failure drops the frame, never the run
                return e
            return None

        with timing.phase("mapping"):
            if self.parallel and len(updates) > 1:
                futures = [self._pool.submit(run, *u) for u in updates]
                errors = [f.result() for f in futures]  # waits for both before any rollback
            else:
                errors = []
                for u in updates:  # a failed occupancy update spares the splats the work
                    skip = any(e is not None for e in errors)
                    errors.append(None if skip else run(*u))
            failed = [(stage, e) for (stage, _, _), e in zip(updates, errors, strict=True) if e is not None]
            for stage, part, _ in updates:
                if not begun.get(stage):
                    continue
                if failed:
                    part.rollback_update()
                else:
                    part.commit_update()
        if failed:
            stage, error = failed[0]
            raise FrameDropped(stage, error, also=[s for s, _ in failed[1:]])

    def _integrate(self, frame: Frame, timing: ViewpointTiming) -> None:
        t0 = time.perf_counter()
        try:
            self.c.occupancy.integrate(frame)
        finally:
            timing.seconds["occupancy_mapping"] = time.perf_counter() - t0

    def _map_splats(self, frame: Frame, timing: ViewpointTiming) -> None:
        t0 = time.perf_counter()
        try:
            self.c.backbone.add_frame(frame)
            self.c.backbone.optimize()
        finally:
            timing.seconds["splat_mapping"] = time.perf_counter() - t0

    def process(self, frame: Frame, record: MappingLog, timing: ViewpointTiming) -> Frame | None:
        """Segment (per the policy) and map one frame, and log it in ``record``.

        Returns:
            The mapped (segmented) frame, or None when nothing of it was mapped: the segmented
            frame failed validation (counted as ``rejected_frames``), or the frame failed in the
            segmenter or in a map (counted in ``record.frames_dropped`` by reason; both maps are
            as they were before it).
        """
        if self.segment_policy == "always" or frame.labels is None:
            try:
                frame = self.segment(frame, timing)
            except ValidationError as e:
                record.count("rejected_frames")
                log.warning("frame rejected: %s", e)
                return None
            except Exception as e:  # noqa: BLE001 - a segmenter failure drops the frame, not the run
                self._dropped(FrameDropped("segmentation", e), frame, record)
                return None
        try:
            self.map(frame, timing)
        except FrameDropped as e:
            self._dropped(e, frame, record)
            return None
        if not frame.valid_depth_mask().any():
            record.count("frames_without_depth")
        record.viewpoints += 1
        record.camera_path.append(list(map(float, frame.camera_center)))
        timing.num_gaussians = self.c.backbone.num_gaussians if self.c.backbone is not None else 0
        timing.rss_mb = peak_rss_mb()
        timing.cuda_mb = cuda_peak_mb()
        record.timings.append(timing.row())
        return frame

    def _dropped(self, drop: FrameDropped, frame: Frame, record: MappingLog) -> None:
        """Count a dropped frame under its reason; warn (with the traceback) once per reason."""
        record.count(DROPPED_PREFIX + drop.reason)
        if drop.reason in self._warned:
            log.debug("frame %d dropped: %s", frame.frame_id, drop)
            return
        self._warned.add(drop.reason)
        with_trace = not isinstance(drop.error, (ValidationError, NonFiniteMapError))
        log.warning(
            "frame %d dropped: %s; neither map keeps any of it (further frames dropped for %s are "
            "only counted, in frames_dropped)",
            frame.frame_id,
            drop,
            drop.reason,
            exc_info=drop.error if with_trace else None,
        )
