"""The frame assembler under faulty streams: corrupt and truncated messages on every camera topic,
repeated messages, duplicated frames and frames older than the newest one passed on."""

import numpy as np

from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.io.bag_topics import BagTopics
from octosplat.io.ros_messages import frame_messages, typestore
from octosplat.transport.assembly import ROLES, FrameAssembler

TOPICS = BagTopics()
ROLE_OF = {getattr(TOPICS, role): role for role in ROLES}
SEC = 1_000_000_000


def _messages(i: int, stamp: int) -> dict[str, bytes]:
    """CDR bytes by role of a small segmented frame ``i`` under ``stamp`` (ns)."""
    rng = np.random.default_rng(i)
    H, W = 6, 8
    frame = Frame(
        rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 1.0, (H, W)).astype(np.float32),
        intrinsics=CameraIntrinsics(W, H, 8.0, 8.0, 4.0, 3.0),
        T_world_cam=look_at([0.1 * i, -0.5, 0.6], [0.1 * i, 0.0, 0.5]),
        labels=rng.integers(0, 3, (H, W)),
        confidence=rng.random((H, W)).astype(np.float32),
    )
    ts = typestore()
    return {
        ROLE_OF[topic]: bytes(ts.serialize_cdr(msg, msg.__msgtype__))
        for topic, msg in frame_messages(frame, TOPICS, stamp)
        if topic in ROLE_OF
    }


def asm_rgb(raw: bytes) -> np.ndarray:
    """The colour image a CDR ``sensor_msgs/Image`` holds."""
    from octosplat.io.ros_messages import decode_color

    return decode_color(typestore().deserialize_cdr(raw, "sensor_msgs/msg/Image"))


def _feed(asm: FrameAssembler, msgs: dict[str, bytes]) -> None:
    for role, raw in msgs.items():
        asm.add(role, raw)


def _stamps(asm: FrameAssembler) -> list[int]:
    out = []
    while (f := asm.next_frame(0.01)) is not None:
        out.append(f.extras["stamp_ns"])
    return out


def test_corrupt_and_truncated_copies_on_every_topic_are_counted_and_spoil_nothing() -> None:
    asm = FrameAssembler(sync_tolerance=0.01, expect_labels=True)
    msgs = _messages(0, 5 * SEC)
    rng = np.random.default_rng(1)
    for role, raw in msgs.items():
        asm.add(role, raw[: len(raw) // 2])  # truncated, its header (and stamp) still readable
        asm.add(role, rng.integers(0, 256, 40, dtype=np.uint8).tobytes())  # garbage
        asm.add(role, raw[:6])  # truncated inside the header
    assert asm.next_frame(0.01) is None
    _feed(asm, msgs)  # the good messages of the same stamp still make their frame
    got = asm.next_frame(0.01)
    assert got is not None and got.extras["stamp_ns"] == 5 * SEC
    np.testing.assert_allclose(got.T_world_cam, look_at([0.0, -0.5, 0.6], [0.0, 0.0, 0.5]), atol=1e-12)
    for role in ROLES:
        assert asm.stats[f"corrupt {role}"] == 3, (role, dict(asm.stats))
    assert asm.stats["frames"] == 1 and asm.stats["duplicate_messages"] == 0


def test_a_corrupt_copy_after_the_good_message_is_rejected_and_the_first_one_kept() -> None:
    asm = FrameAssembler(sync_tolerance=0.01, expect_labels=True)
    msgs = _messages(0, 5 * SEC)
    asm.add("color", msgs["color"])
    asm.add("color", msgs["color"][:-7])  # truncated after the good one
    asm.add("color", _messages(1, 5 * SEC)["color"])  # a second valid colour image, same stamp
    _feed(asm, {r: raw for r, raw in msgs.items() if r != "color"})
    got = asm.next_frame(0.01)
    assert got is not None
    np.testing.assert_array_equal(got.rgb, asm_rgb(msgs["color"]))
    assert asm.stats["corrupt color"] == 1 and asm.stats["duplicate_messages"] == 1


def test_an_invalid_message_is_counted_under_its_field() -> None:
    ts = typestore()
    asm = FrameAssembler(sync_tolerance=0.01)
    msgs = _messages(0, 5 * SEC)
    depth = ts.deserialize_cdr(msgs["depth"], "sensor_msgs/msg/Image")
    depth.encoding = "bgr8"  # colour bytes where depth is due
    asm.add("depth", bytes(ts.serialize_cdr(depth, depth.__msgtype__)))
    assert asm.stats["invalid depth.encoding"] == 1
    _feed(asm, {r: msgs[r] for r in ("color", "camera_info", "pose")})
    assert asm.next_frame(0.01) is None  # still waiting for a valid depth image


def test_a_duplicated_frame_is_dropped_and_counted() -> None:
    asm = FrameAssembler(sync_tolerance=0.01, expect_labels=True)
    first, second = _messages(0, 5 * SEC), _messages(1, 6 * SEC)
    _feed(asm, first)
    _feed(asm, first)  # the same frame again, same stamp
    _feed(asm, second)
    shifted = _messages(1, 6 * SEC + 4_000_000)  # within the sync tolerance of the second
    _feed(asm, shifted)
    assert _stamps(asm) == [5 * SEC, 6 * SEC]
    assert asm.stats["duplicate_frames"] == 2 and asm.stats["frames"] == 2


def test_a_frame_older_than_the_newest_passed_on_is_dropped_and_counted() -> None:
    asm = FrameAssembler(sync_tolerance=0.01, expect_labels=True)
    old, new, newer = _messages(0, 5 * SEC), _messages(1, 6 * SEC), _messages(2, 7 * SEC)
    # the old frame's messages arrive first, but it completes only after the new one went out
    _feed(asm, {r: raw for r, raw in old.items() if r != "pose"})
    _feed(asm, new)
    asm.add("pose", old["pose"])
    _feed(asm, newer)
    assert _stamps(asm) == [6 * SEC, 7 * SEC]
    assert asm.stats["stale_frames"] == 1 and asm.stats["duplicate_frames"] == 0
    # frame ids count the frames passed on, without gaps
    asm.reset_order()  # a robot whose clock starts over
    _feed(asm, old)
    got = asm.next_frame(0.01)
    assert got is not None and got.extras["stamp_ns"] == 5 * SEC and got.frame_id == 2
