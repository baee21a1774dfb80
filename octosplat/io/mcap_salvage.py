"""Read what is readable from an MCAP file whose writer died: no footer, no summary, a torn tail.

rosbags' reader needs ``metadata.yaml`` and the MCAP footer, which a killed recorder never
writes. This scanner walks the records from the start and yields every complete message.

It follows the MCAP spec (https://mcap.dev/spec): records are ``opcode u8, length u64, body``;
Schema (0x03), Channel (0x04) and Message (0x05) records are read at top level and inside Chunk
(0x06) records (compression ``""``, ``"zstd"`` or ``"lz4"``, CRC checked when non-zero); all
other records are skipped. The scan stops at the first record that runs past the end of the
file (or at DataEnd / Footer) and reports how many bytes were left unread. It never writes.
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END, OP_FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0F, 0x02

__all__ = ["SalvageReport", "salvage_messages"]


@dataclass
class SalvageReport:
    """What a salvage scan found.

    Attributes:
        messages: complete messages yielded.
        chunks: complete chunks read.
        bad_chunks: chunks skipped for a CRC mismatch, unknown compression or bad content.
        unread_bytes: bytes after the last complete record (the torn tail).
        complete: True when the scan reached DataEnd or the Footer (the file was closed).
        topics: topic -> message type of the channels seen.
    """

    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    unread_bytes: int = 0
    complete: bool = False
    topics: dict[str, str] = field(default_factory=dict)


class _Truncated(Exception):
    pass


def _string(buf: memoryview, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, off)
    off += 4
    if off + n > len(buf):
        raise _Truncated
    return bytes(buf[off : off + n]).decode("utf-8"), off + n


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # Python >= 3.14
        except ImportError:
            from backports import zstd
        return zstd.decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


class _Scanner:
    def __init__(self, report: SalvageReport) -> None:
        self.report = report
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}

    def records(self, buf: memoryview, nested: bool) -> Iterator[tuple[str, str, int, bytes]]:
        off = 0
        while off < len(buf):
            if off + 9 > len(buf):
                raise _Truncated(off)
            op = buf[off]
            (length,) = struct.unpack_from("<Q", buf, off + 1)
            start, end = off + 9, off + 9 + length
            if end > len(buf):
                raise _Truncated(off)
            body = buf[start:end]
            if op == OP_SCHEMA:
                (sid,) = struct.unpack_from("<H", body, 0)
                name, _ = _string(body, 2)
                self.schemas[sid] = name
            elif op == OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, _ = _string(body, 4)
                msgtype = self.schemas.get(sid, "")
                self.channels[cid] = (topic, msgtype)
                self.report.topics[topic] = msgtype
            elif op == OP_MESSAGE:
                cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
                if cid in self.channels:
                    topic, msgtype = self.channels[cid]
                    self.report.messages += 1
                    yield topic, msgtype, log_time, bytes(body[22:])
            elif op == OP_CHUNK and not nested:
                yield from self._chunk(body)
            elif op in (OP_DATA_END, OP_FOOTER) and not nested:
                self.report.complete = True
                return
            off = end

    def _chunk(self, body: memoryview) -> Iterator[tuple[str, str, int, bytes]]:
        try:
            _t0, _t1, size, crc = struct.unpack_from("<QQQI", body, 0)
            compression, off = _string(body, 28)
            (n,) = struct.unpack_from("<Q", body, off)
            data = _decompress(bytes(body[off + 8 : off + 8 + n]), compression, size)
            if len(data) != size or (crc and zlib.crc32(data) != crc):
                raise ValueError("chunk size or CRC mismatch")
        except (ValueError, struct.error, _Truncated, OSError) as e:
            self.report.bad_chunks += 1
            log.warning("skipping an unreadable MCAP chunk: %s", e)
            return
        self.report.chunks += 1
        try:
            yield from self.records(memoryview(data), nested=True)
        except (_Truncated, struct.error) as e:
            self.report.bad_chunks += 1
            log.warning("MCAP chunk ends inside a record: %s", e)


def salvage_messages(
    path: str | Path, report: SalvageReport | None = None
) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` for every complete message in ``path``.

    Reads the file record by record (memory stays at one record or chunk).

    Args:
        path: an ``.mcap`` file, possibly truncated.
        report: filled in while scanning (counts, unread tail, topics).

    Raises:
        ValueError: when the file does not start with the MCAP magic (an empty file, or one cut
            inside the magic, simply has no messages).
    """
    report = report if report is not None else SalvageReport()
    path = Path(path)
    size = path.stat().st_size
    scanner = _Scanner(report)
    with path.open("rb") as fh:
        magic = fh.read(len(MAGIC))
        if len(magic) < len(MAGIC) and MAGIC.startswith(magic):  # killed before the first flush
            report.unread_bytes = size
            return
        if magic != MAGIC:
            raise ValueError(f"{path} is not an MCAP file")
        while True:
            start = fh.tell()
            head = fh.read(9)
            if not head:
                return
            if len(head) < 9:
                report.unread_bytes = size - start
                return
            op = head[0]
            (length,) = struct.unpack("<Q", head[1:])
            if start + 9 + length > size:
                report.unread_bytes = size - start
                return
            if op in (OP_DATA_END, OP_FOOTER):
                report.complete = True
                return
            if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK):
                fh.seek(length, 1)
                continue
            record = head + fh.read(length)
            try:
                yield from scanner.records(memoryview(record), nested=False)
            except (_Truncated, struct.error) as e:
                log.warning("skipping a malformed MCAP record at byte %d: %s", start, e)
