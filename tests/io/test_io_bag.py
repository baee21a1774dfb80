"""Record frames to rosbag2/MCAP and replay them; bags from other tools; corrupt and torn bags."""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer

from octosplat.core.errors import ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth
from octosplat.io.bag import BagFrameSource, BagRecorder, BagTopics, inspect_bag, read_bag
from octosplat.io.ros_messages import (
    R_BODY_OPTICAL,
    camera_info_msg,
    image_msg,
    pose_stamped_msg,
    transform_stamped_msg,
    typestore,
)

H, W = 24, 32
K = CameraIntrinsics(W, H, 30.0, 31.0, 15.25, 12.75)


def _frames(n: int = 4, segmented: bool = True, with_gt: bool = True, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        depth = rng.uniform(0.2, 1.5, (H, W)).astype(np.float32)
        depth[0, :3] = [0.0, np.nan, np.inf]  # invalid pixels survive the trip
        labels = rng.integers(0, 3, (H, W)) if segmented else None
        conf = rng.uniform(0, 1, (H, W)).astype(np.float32) if segmented else None
        gt = None
        if with_gt:
            gt = GroundTruth(rng.integers(0, 3, (H, W)), rng.integers(-1, 9, (H, W)), depth.copy())
        T = look_at([0.1 * i, -0.6, 0.4], [0.0, 0.0, 0.3 + 0.01 * i])
        out.append(
            Frame(
                rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                depth,
                K,
                T,
                timestamp=100.0 + 0.25 * i,
                labels=labels,
                confidence=conf,
                ground_truth=gt,
                frame_id=i,
            )
        )
    return out


def _record(path: Path, frames: list[Frame], **kwargs) -> Path:
    with BagRecorder(path, **kwargs) as rec:
        for f in frames:
            rec.write(f)
    return path


def _assert_same_frame(a: Frame, b: Frame) -> None:
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.depth, b.depth, equal_nan=True) and b.depth.dtype == np.float32
    assert a.intrinsics == b.intrinsics
    assert np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-12)
    assert b.timestamp == pytest.approx(a.timestamp, abs=1e-9)
    if a.labels is None:
        assert b.labels is None and b.confidence is None
    else:
        assert np.array_equal(a.labels, b.labels) and np.array_equal(a.confidence, b.confidence)
    if a.ground_truth is None:
        assert b.ground_truth is None
    else:
        for name in ("labels", "instances", "depth"):
            x, y = getattr(a.ground_truth, name), getattr(b.ground_truth, name)
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f")


def test_simulator_ground_truth_round_trips_with_its_frame_index(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    frames = []
    for i, f in enumerate(_frames(3)):
        gt = f.ground_truth
        full = GroundTruth(
            gt.labels,
            gt.instances,
            gt.depth,
            stuff=rng.uniform(size=(H, W)) < 0.3,
            rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        )
        frames.append(dataclasses.replace(f, ground_truth=full, frame_id=10 + 7 * i))
    out = list(BagFrameSource(_record(tmp_path / "gt", frames)))
    assert [f.frame_id for f in out] == [10, 17, 24]  # the simulator's indices, not the bag order
    for a, b in zip(frames, out):
        _assert_same_frame(a, b)
        assert b.ground_truth.stuff.dtype == bool
        assert np.array_equal(a.ground_truth.stuff, b.ground_truth.stuff)
        assert np.array_equal(a.ground_truth.rgb, b.ground_truth.rgb)


def test_record_then_replay_gives_identical_frames(tmp_path: Path) -> None:
    frames = _frames(4) + _frames(2, segmented=False, with_gt=False, seed=1)
    for i, f in enumerate(frames[4:]):
        object.__setattr__(f, "timestamp", 102.0 + i)
    bag = _record(tmp_path / "run", frames)
    assert (bag / "metadata.yaml").exists()
    src = BagFrameSource(bag)
    out = list(src)
    assert len(out) == 6 and [f.frame_id for f in out] == list(range(6))
    for a, b in zip(frames, out):
        _assert_same_frame(a, b)
    assert src.stats.frames == 6 and src.stats.total_skipped == 0 and not src.stats.salvaged
    assert src.stats.notes["no labels"] == 2
    topics = inspect_bag(bag)
    assert topics["/camera/color/image_raw"] == "sensor_msgs/msg/Image"
    assert topics["/camera/pose"] == "geometry_msgs/msg/PoseStamped"


def test_recorded_messages_are_standard(tmp_path: Path) -> None:
    bag = _record(tmp_path / "run", _frames(1))
    ts = typestore()
    seen = {}
    with Reader(bag) as reader:
        for c, t, raw in reader.messages():
            seen[c.topic] = (t, ts.deserialize_cdr(raw, c.msgtype))
    stamps = {t for t, _ in seen.values()} | {
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in seen.values()
    }
    assert stamps == {100 * 10**9}  # one shared stamp, also the log time
    enc = {topic: m.encoding for topic, (_, m) in seen.items() if hasattr(m, "encoding")}
    assert enc["/camera/color/image_raw"] == "rgb8" and enc["/camera/depth/image_raw"] == "32FC1"
    assert enc["/octosplat/labels"] == "mono8" and enc["/octosplat/confidence"] == "32FC1"
    info = seen["/camera/color/camera_info"][1]
    assert info.k[2] == pytest.approx(K.cx - 0.5) and info.k[5] == pytest.approx(K.cy - 0.5)
    assert seen["/camera/pose"][1].header.frame_id == "world"


def test_non_increasing_stamps_are_spread_and_recorder_refuses_existing_path(tmp_path: Path) -> None:
    frames = _frames(3)
    for f in frames:
        object.__setattr__(f, "timestamp", 0.0)
    with BagRecorder(tmp_path / "b") as rec:
        stamps = [rec.write(f) for f in frames]
    assert stamps == [0, 1_000_000, 2_000_000] and rec.restamped == 2
    assert len(list(read_bag(tmp_path / "b"))) == 3
    with pytest.raises(ValidationError, match="bag.path"):
        BagRecorder(tmp_path / "b")
    with pytest.raises(ValidationError, match="open recorder"):
        rec.write(frames[0])


@pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")
@pytest.mark.parametrize("durable", [True, False])
def test_killed_recorder_bag_is_salvaged(tmp_path: Path, durable: bool) -> None:
    bag = tmp_path / "killed"
    script = textwrap.dedent(
        f"""
        import os, signal
        import numpy as np
        from octosplat.core.types import CameraIntrinsics, Frame
        from octosplat.io.bag import BagRecorder
        K = CameraIntrinsics.from_fov(32, 24, 60.0)
        rec = BagRecorder({str(bag)!r}, durable={durable})
        for i in range(5):
            rec.write(Frame(np.full((24, 32, 3), i, np.uint8), np.full((24, 32), 0.5, np.float32), K,
                            np.eye(4), timestamp=1.0 + i))
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    # what rosbags does with it (0.11): no metadata.yaml, and an MCAP file without footer
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(FileNotFoundError):
        Reader(bag)
    mcap = next(bag.glob("*.mcap"))
    with pytest.raises(ReaderError):
        with Reader(mcap):
            pass
    src = BagFrameSource(bag)
    out = list(src)
    assert src.stats.salvaged
    if durable:  # every frame was sealed in its own chunk before the kill
        assert [int(f.rgb[0, 0, 0]) for f in out] == [0, 1, 2, 3, 4]
    else:  # rosbags kept the pending chunk in memory: the frames are lost, the replay survives
        assert len(out) < 5


def test_truncated_final_chunk_keeps_earlier_frames(tmp_path: Path) -> None:
    frames = _frames(4)
    bag = _record(tmp_path / "full", frames)
    torn = tmp_path / "torn"
    torn.mkdir()
    data = next(bag.glob("*.mcap")).read_bytes()
    # the index/summary follows the data; find where the last frame's chunk starts and cut into it
    with_three = _record(tmp_path / "three", frames[:3])
    cut = len(next(with_three.glob("*.mcap")).read_bytes()) - 200  # inside frame 4's chunk
    (torn / "torn.mcap").write_bytes(data[:cut])
    src = BagFrameSource(torn)
    out = list(src)
    assert len(out) == 3 and src.stats.salvaged and src.stats.unread_bytes > 0
    for a, b in zip(frames, out):
        _assert_same_frame(a, b)
    shutil.rmtree(with_three)


def test_compressed_bag_round_trips_and_salvages(tmp_path: Path) -> None:
    frames = _frames(3)
    bag = _record(tmp_path / "z", frames, compress=True)
    for a, b in zip(frames, read_bag(bag)):
        _assert_same_frame(a, b)
    torn = tmp_path / "torn"
    torn.mkdir()
    data = next(bag.glob("*.mcap")).read_bytes()
    (torn / "torn.mcap").write_bytes(data[: len(data) - 100])  # footer and summary gone
    src = BagFrameSource(torn)
    out = list(src)
    assert src.stats.salvaged and len(out) == 3  # zstd chunks decompressed by the salvage scan
    for a, b in zip(frames, out):
        _assert_same_frame(a, b)


def test_damaged_closed_bag_ends_the_replay_without_raising(tmp_path: Path) -> None:
    bag = _record(tmp_path / "z", _frames(4), compress=True)
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    for i in range(len(data) // 2, len(data) // 2 + 64):
        data[i] ^= 0x5A  # damage the middle of the compressed chunks
    mcap.write_bytes(bytes(data))
    src = BagFrameSource(bag)
    out = list(src)  # must not raise
    assert len(out) < 4 and src.stats.skipped["bag read error"] >= 1


def _writer(path: Path, storage: StoragePlugin = StoragePlugin.MCAP) -> Writer:
    w = Writer(path, version=9, storage_plugin=storage)
    w.open()
    return w


def _put(w: Writer, conns: dict, topic: str, msg, t: int, raw: bytes | None = None) -> None:
    ts = typestore()
    if topic not in conns:
        conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=ts)
    w.write(conns[topic], t, raw if raw is not None else ts.serialize_cdr(msg, msg.__msgtype__))


def test_corrupt_and_mismatched_messages_are_skipped_and_counted(tmp_path: Path) -> None:
    frames = _frames(6, with_gt=False)
    bag = tmp_path / "bad"
    w, conns = _writer(bag), {}
    t = BagTopics()
    for i, f in enumerate(frames):
        s = int(f.timestamp * 1e9)
        _put(w, conns, t.camera_info, camera_info_msg(K, s, "cam"), s)
        _put(w, conns, t.pose, pose_stamped_msg(f.T_world_cam, s, "world"), s)
        _put(w, conns, t.color, image_msg(f.rgb, "rgb8", s, "cam"), s)
        depth = image_msg(f.depth, "32FC1", s, "cam")
        if i == 1:  # a message cut short: its header reads, its body does not
            raw = bytes(typestore().serialize_cdr(depth, depth.__msgtype__))
            _put(w, conns, t.depth, depth, s, raw=raw[: len(raw) // 2])
        elif i == 5:  # bytes that are not CDR at all
            _put(w, conns, t.depth, depth, s, raw=b"\x07\x07junk")
        elif i == 2:  # an image smaller than the colour image
            _put(w, conns, t.depth, image_msg(f.depth[:-4], "32FC1", s, "cam"), s)
        else:
            _put(w, conns, t.depth, depth, s)
        labels = f.labels.astype(np.uint8)
        if i == 3:
            labels[0, 0] = 7  # not a class
        _put(w, conns, t.labels, image_msg(labels, "mono8", s, "cam"), s)
        _put(w, conns, t.confidence, image_msg(f.confidence, "32FC1", s, "cam"), s)
    w.close()
    src = BagFrameSource(bag)
    out = list(src)
    assert [f.timestamp for f in out] == [frames[0].timestamp, frames[4].timestamp]
    _assert_same_frame(frames[0], out[0])
    # the non-CDR message is counted, and so is the frame it leaves without depth
    assert dict(src.stats.skipped) == {
        "corrupt /camera/depth/image_raw": 2,
        "unmatched depth": 1,
        "invalid frame.depth": 1,
        "invalid frame.labels": 1,
    }


def _tool_bag(path: Path, frames: list[Frame], storage: StoragePlugin) -> None:
    """A bag as a RealSense driver + robot would record it: bgr8, 16UC1 mm, TF, odd topic names."""
    w, conns = _writer(path, storage), {}
    T_base_link = np.eye(4)
    T_base_link[:3, 3] = [0.05, 0.0, 0.3]
    T_link_optical = np.eye(4)
    T_link_optical[:3, :3] = R_BODY_OPTICAL
    static = typestore().types["tf2_msgs/msg/TFMessage"](
        transforms=[
            transform_stamped_msg(T_base_link, 0, "base_link", "camera_link"),
            transform_stamped_msg(T_link_optical, 0, "camera_link", "camera_color_optical_frame"),
        ]
    )
    _put(w, conns, "/tf_static", static, 1)
    for f in frames:
        s = int(f.timestamp * 1e9)
        T_world_base = f.T_world_cam @ np.linalg.inv(T_base_link @ T_link_optical)
        tf = typestore().types["tf2_msgs/msg/TFMessage"](
            transforms=[transform_stamped_msg(T_world_base, s, "odom", "base_link")]
        )
        _put(w, conns, "/tf", tf, s)
        _put(w, conns, "/rs/color/camera_info", camera_info_msg(K, s, "camera_color_optical_frame"), s)
        _put(w, conns, "/rs/color/image_raw", image_msg(f.rgb[..., ::-1], "bgr8", s, "cam"), s + 500)
        mm = np.nan_to_num(f.depth * 1000.0, nan=0.0, posinf=0.0).round().astype(np.uint16)
        _put(
            w, conns, "/rs/aligned_depth_to_color/image_raw", image_msg(mm, "16UC1", s + 2_000_000, "cam"), s
        )
    w.close()


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_bag_from_another_tool_replays(tmp_path: Path, storage: StoragePlugin) -> None:
    frames = _frames(3, segmented=False, with_gt=False)
    bag = tmp_path / "tool"
    _tool_bag(bag, frames, storage)
    topics = BagTopics(
        color="/rs/color/image_raw",
        depth="/rs/aligned_depth_to_color/image_raw",
        camera_info="/rs/color/camera_info",
        world_frame="odom",
        camera_frame="camera_color_optical_frame",
        labels=None,
        confidence=None,
    )
    src = BagFrameSource(bag, topics, sync_tolerance=0.005)
    out = list(src)
    assert len(out) == 3 and src.stats.total_skipped == 0
    for a, b in zip(frames, out):
        assert np.array_equal(a.rgb, b.rgb)  # bgr8 swapped back
        expected = np.nan_to_num(a.depth * 1000.0, nan=0.0, posinf=0.0).round() / 1000.0
        assert np.allclose(b.depth, expected, atol=1e-6)  # millimetres to metres, 0 = no depth
        assert np.allclose(b.T_world_cam, a.T_world_cam, atol=1e-9)  # odom->base->link->optical
        assert b.labels is None and b.intrinsics == K
    # exact matching alone cannot pair the depth images recorded 2 ms after the colour
    strict = BagFrameSource(bag, topics, sync_tolerance=0.0)
    assert list(strict) == [] and strict.stats.skipped["unmatched depth"] == 3
    # naming the body frame instead of the optical frame needs the REP 103 rotation
    body = BagFrameSource(
        bag,
        topics.model_copy(update={"camera_frame": "camera_link"}),
        camera_frame_is_optical=False,
        sync_tolerance=0.005,
    )
    for a, b in zip(frames, body):
        assert np.allclose(b.T_world_cam, a.T_world_cam, atol=1e-9)


def test_pose_in_another_frame_and_missing_pose_are_counted(tmp_path: Path) -> None:
    frames = _frames(2, with_gt=False)
    bag = tmp_path / "p"
    w, conns = _writer(bag), {}
    t = BagTopics()
    for i, f in enumerate(frames):
        s = int(f.timestamp * 1e9)
        _put(w, conns, t.camera_info, camera_info_msg(K, s, "cam"), s)
        _put(w, conns, t.pose, pose_stamped_msg(f.T_world_cam, s, "map" if i == 0 else "world"), s)
        _put(w, conns, t.color, image_msg(f.rgb, "rgb8", s, "cam"), s)
        _put(w, conns, t.depth, image_msg(f.depth, "32FC1", s, "cam"), s)
    w.close()
    src = BagFrameSource(bag)
    out = list(src)
    assert len(out) == 1 and out[0].timestamp == frames[1].timestamp
    assert src.stats.skipped["pose in frame 'map'"] == 1 and src.stats.skipped["no pose"] == 1


def test_unreadable_paths_raise_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        BagFrameSource(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValidationError, match="bag"):
        BagFrameSource(tmp_path / "empty")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"definitely not mcap")
    with pytest.raises(ValidationError, match="bag"):
        BagFrameSource(tmp_path / "junk")
    with pytest.raises(ValidationError, match="sync_tolerance"):
        BagFrameSource(_record(tmp_path / "ok", _frames(1)), sync_tolerance=-1.0)
