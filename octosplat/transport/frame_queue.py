"""A newest-wins buffer of frames between a producer thread and one consumer.

Every transport hands frames to the mapping loop through one of these: the producer calls
:meth:`FrameQueue.put` (the oldest frames are dropped beyond ``maxsize``, so a slow consumer
always sees the newest view), the consumer iterates :meth:`FrameQueue.frames` or polls
:meth:`FrameQueue.get`, and :meth:`FrameQueue.close` ends the stream.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator

from octosplat.core.types import Frame


class FrameQueue:
    """Thread-safe bounded frame buffer that drops the oldest frame when full.

    Args:
        maxsize: frames held before the oldest is dropped (>= 1).

    Attributes:
        dropped: frames dropped so far to make room for newer ones.
    """

    def __init__(self, maxsize: int) -> None:
        self.maxsize = maxsize
        self.dropped = 0
        self._lock = threading.Lock()
        self._queue: queue.Queue[Frame | None] = queue.Queue()

    def put(self, frame: Frame) -> int:
        """Queue ``frame``; returns how many older frames were dropped to make room."""
        dropped = 0
        with self._lock:
            while self._queue.qsize() >= self.maxsize:
                try:
                    self._queue.get_nowait()
                    dropped += 1
                except queue.Empty:
                    break
            self._queue.put(frame)
            self.dropped += dropped
        return dropped

    def frames(self) -> Iterator[Frame]:
        """Frames as they are put, until :meth:`close`."""
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            yield frame

    def get(self, timeout: float) -> Frame | None:
        """The next frame, or None after ``timeout`` seconds (or once closed)."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        """End :meth:`frames`."""
        self._queue.put(None)
