"""Record observations to a rosbag2 MCAP bag; replay lives in :mod:`octosplat.io.bag_replay`.

:class:`BagRecorder` writes each :class:`~octosplat.core.types.Frame` as standard ROS 2 messages;
:class:`BagFrameSource` / :func:`read_bag` (re-exported here) turn a bag back into frames.

Recorded per frame, all with one shared header stamp (``round(frame.timestamp * 1e9)`` ns, bumped
by 1 ms when not increasing) that is also the bag's log time; topic names are :class:`BagTopics`:
colour ``Image`` rgb8, depth ``Image`` 32FC1 in metres, labels ``Image`` mono8 and confidence
``Image`` 32FC1 (when segmented), ``CameraInfo``, the camera pose ``T_world_cam`` as a
``PoseStamped`` in ``world_frame`` (OpenCV axes = a ROS optical frame), and, for simulated
frames, ground-truth labels (mono8), depth (32FC1) and instances (32SC1).

Crash safety: the bag is closed (index and ``metadata.yaml`` written) in ``close``/``__exit__``
whatever happened, never aborted. With ``durable=True`` every frame is sealed into its own MCAP
chunk and flushed to the OS (``fsync=True`` also to disk). A recorder that is killed leaves no
``metadata.yaml`` and no MCAP footer, which rosbags' reader refuses (``FileNotFoundError`` for
the missing ``metadata.yaml``, ``ReaderError: File end magic is invalid`` for the ``.mcap``
itself, as of rosbags 0.11); the replay then falls back to :mod:`octosplat.io.mcap_salvage` and
yields every frame whose chunk was complete (all of them with ``durable=True``).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from octosplat.core.errors import ValidationError
from octosplat.core.types import Frame
from octosplat.io.bag_replay import BagFrameSource, ReplayStats, inspect_bag, read_bag
from octosplat.io.bag_topics import BagTopics
from octosplat.io.ros_messages import frame_messages, typestore

log = logging.getLogger(__name__)

RESTAMP_NS = 1_000_000
"""Spacing given to frames whose stamps do not increase."""

__all__ = ["BagFrameSource", "BagRecorder", "BagTopics", "ReplayStats", "inspect_bag", "read_bag"]


class BagRecorder:
    """Write frames to a new rosbag2 (version 9, MCAP storage) folder.

    Args:
        path: the bag folder to create (must not exist).
        topics: topic and frame names.
        durable: seal each frame into its own MCAP chunk and flush it, so a killed process
            loses at most the frame being written. Without it rosbags keeps up to 1 MiB of
            messages in memory (less than one 640x480 frame, but many small ones).
        fsync: also fsync after each frame (survives power loss; slower).
        compress: zstd-compress each chunk (MCAP storage compression; smaller, costs CPU).

    Raises:
        ValidationError: when ``path`` exists already.
    """

    def __init__(
        self,
        path: str | Path,
        topics: BagTopics | None = None,
        *,
        durable: bool = True,
        fsync: bool = False,
        compress: bool = False,
    ) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise ValidationError("bag.path", str(self.path), "a path that does not exist yet")
        self.topics = topics or BagTopics()
        self.durable = durable
        self.fsync = fsync
        self.frames_written = 0
        self.restamped = 0
        self._last_stamp = -1
        self._connections: dict[str, Any] = {}
        self._flush_warned = False
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._closed = False

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _connection(self, topic: str, msgtype: str) -> Any:
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=typestore())
            self._connections[topic] = conn
        return conn

    def _put(self, topic: str | None, msg: Any, stamp: int) -> None:
        if topic is None:
            return
        msgtype = msg.__msgtype__
        raw = typestore().serialize_cdr(msg, msgtype)
        self._writer.write(self._connection(topic, msgtype), stamp, raw)

    def _stamp(self, frame: Frame, stamp: int | None) -> int:
        s = int(round(frame.timestamp * 1e9)) if stamp is None else int(stamp)
        if s < 0:
            raise ValidationError("frame.timestamp", frame.timestamp, "a time >= 0")
        if s <= self._last_stamp:
            if self.restamped == 0:
                log.warning("frame stamps are not increasing; recording them 1 ms apart")
            self.restamped += 1
            s = self._last_stamp + RESTAMP_NS
        self._last_stamp = s
        return s

    def write(self, frame: Frame, stamp: int | None = None) -> int:
        """Record ``frame``; returns the header stamp used (ns).

        Args:
            frame: a validated frame.
            stamp: header stamp in ns (default ``frame.timestamp``).

        Raises:
            ValidationError: when the recorder is closed or the frame is not a :class:`Frame`.
        """
        if self._closed:
            raise ValidationError("bag", str(self.path), "an open recorder")
        if not isinstance(frame, Frame):
            raise ValidationError("frame", type(frame).__name__, "a Frame")
        s = self._stamp(frame, stamp)
        for topic, msg in frame_messages(frame, self.topics, s):
            self._put(topic, msg, s)
        self.frames_written += 1
        if self.durable:
            self._seal()
        return s

    def _seal(self) -> None:
        """Close the pending MCAP chunk and flush it (rosbags' writer keeps chunks in memory)."""
        storage = getattr(self._writer, "storage", None)
        try:
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
            if self.fsync:
                os.fsync(storage.bio.fileno())
        except AttributeError:
            if not self._flush_warned:
                log.warning("this rosbags version hides its MCAP chunks; frames are sealed only on close")
                self._flush_warned = True

    def close(self) -> None:
        """Finish the bag (index, footer, ``metadata.yaml``); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
