"""What the Zenoh transport refuses to take in: oversized messages (counted, never decoded) and
payloads that are not CDR (a pickle is parsed as CDR and rejected, never unpickled)."""

from __future__ import annotations

import pathlib
import pickle
import socket
import struct
import time

import numpy as np
import pytest

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.transport.products import transport_counters
from octosplat.transport.zenoh_transport import ZenohTransport

zenoh = pytest.importorskip("zenoh")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(i: int, H: int = 24, W: int = 32) -> Frame:
    rng = np.random.default_rng(i)
    return Frame(
        rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 1.0, (H, W)).astype(np.float32),
        intrinsics=CameraIntrinsics(W, H, W, W, W / 2, H / 2),
        T_world_cam=look_at([0.1 * i, -0.5, 0.6], [0.1 * i, 0.0, 0.5]),
        timestamp=1.0 + 0.1 * i,
    )


class _Recorder:
    """Wraps a transport's assembler ``add`` and records the size of every message it got."""

    def __init__(self, transport: ZenohTransport) -> None:
        self.sizes: list[tuple[str, int]] = []
        self._add = transport.assembler.add
        transport.assembler.add = self

    def __call__(self, role: str, raw: bytes) -> None:
        self.sizes.append((role, len(raw)))
        self._add(role, raw)


def _pair(**mapper_kw):
    port = _free_port()
    robot = ZenohTransport(ZenohTransport.Config(listen=[f"tcp/127.0.0.1:{port}"], connect=[]))
    mapper = ZenohTransport(ZenohTransport.Config(connect=[f"tcp/127.0.0.1:{port}"], **mapper_kw))
    return robot, mapper


def _put(transport: ZenohTransport, topic: str, payload: bytes) -> None:
    """``payload`` on ``topic``'s key, reliably (a plain put may drop fragments of a big message)."""
    key = transport.key(topic)
    transport.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def _first_frame(robot: ZenohTransport, mapper: ZenohTransport, make, seconds: float = 15.0) -> Frame | None:
    """Publish ``make(i)`` every 0.2 s until the mapper has a frame (the link takes a moment)."""
    deadline, i = time.monotonic() + seconds, 0
    while time.monotonic() < deadline:
        robot.publish_frame(make(i))
        i += 1
        got = mapper.next_frame(timeout=0.2)
        if got is not None:
            return got
    return None


def _wait_for(predicate, seconds: float = 5.0) -> bool:
    deadline = time.monotonic() + seconds
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.02)
    return predicate()


def test_oversized_messages_are_counted_and_never_decoded():
    robot, mapper = _pair(max_payload_bytes=8192)
    spy = _Recorder(mapper)
    try:
        assert _first_frame(robot, mapper, _frame) is not None, mapper.stats  # 24x32: under the limit
        robot.publish_frame(_frame(50, H=48, W=64))  # colour 9 KiB, depth 12 KiB: over it
        assert _wait_for(lambda: mapper.stats["invalid depth.payload_bytes"] == 1), mapper.stats
        assert _wait_for(lambda: mapper.stats["invalid color.payload_bytes"] == 1), mapper.stats
        assert all(n <= 8192 for _, n in spy.sizes), spy.sizes  # nothing over the limit was parsed
        assert mapper.next_frame(timeout=0.5) is None  # its frame never completes
        counters = transport_counters(mapper)  # what metrics.json records
        assert counters["invalid color.payload_bytes"] == 1 and counters["rejected"] == 2
        assert not any(k.startswith("corrupt") for k in counters)
        robot.publish_frame(_frame(60))  # the link and the assembler carry on
        got = mapper.next_frame(timeout=5.0)
        assert got is not None and got.timestamp == pytest.approx(_frame(60).timestamp)
    finally:
        mapper.close()
        robot.close()


def test_the_default_limit_takes_a_vga_rgbd_frame_and_refuses_more_than_16_mib():
    robot, mapper = _pair()
    assert mapper.config.max_payload_bytes == 16 * 2**20
    try:
        got = _first_frame(robot, mapper, lambda i: _frame(i, H=480, W=640), seconds=30.0)
        assert got is not None and got.rgb.shape == (480, 640, 3), mapper.stats
        _put(robot, mapper.config.topics.color, bytes(16 * 2**20 + 1))
        assert _wait_for(lambda: mapper.stats["invalid color.payload_bytes"] == 1, 10.0), mapper.stats
    finally:
        mapper.close()
        robot.close()


class _Exploit:
    """Unpickling this creates ``marker``: the proof that some code unpickled received bytes."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return pathlib.Path.touch, (self.marker,)


def test_a_pickle_with_a_cdr_header_is_rejected_and_never_unpickled(tmp_path):
    marker = tmp_path / "unpickled"
    # a CDR little-endian encapsulation and a header stamp of 5 s, then a malicious pickle: every
    # camera message of one stamp, so the frame completes and each payload is decoded
    payload = b"\x00\x01\x00\x00" + struct.pack("<iI", 5, 0) + pickle.dumps(_Exploit(marker))
    robot, mapper = _pair()
    try:
        assert _first_frame(robot, mapper, _frame) is not None, mapper.stats
        topics = mapper.config.topics
        for topic in (topics.color, topics.depth, topics.camera_info, topics.pose):
            _put(robot, topic, payload)
        assert _wait_for(lambda: transport_counters(mapper)["rejected"] >= 1), mapper.stats
        assert any(k.startswith("corrupt ") for k in mapper.stats), mapper.stats
        assert not marker.exists()
    finally:
        mapper.close()
        robot.close()


def test_a_limit_below_a_kibibyte_names_the_field():
    from pydantic import ValidationError as PydanticError

    with pytest.raises(PydanticError, match="max_payload_bytes"):
        ZenohTransport.Config(max_payload_bytes=100)
