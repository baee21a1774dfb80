"""Replay a rosbag2 bag (ours or another tool's, closed or not) as validated frames.

:class:`BagFrameSource` iterates frames and counts what it skipped; :func:`read_bag` is the
plain iterator. Reading only: recording is :class:`octosplat.io.bag.BagRecorder`.

Replay synchronises messages by header stamp: each colour image is an anchor; every other stream
contributes its message with the same stamp, or the nearest within ``sync_tolerance``. Depth is
required; labels are attached when a label image matches (else the frame comes without
segmentation, counted in ``notes``), with confidence 1 where no confidence image matches;
ground truth is attached when all three ground-truth images match. Camera intrinsics fall back
to the nearest ``CameraInfo`` at any time (intrinsics are constant). Images of a ``CameraInfo``
with non-zero plumb_bob / rational_polynomial distortion are undistorted to its pinhole ``K``
(:mod:`octosplat.io.undistort`, counted in ``notes``); other non-zero distortion is rejected
(``invalid camera_info.d``) and its frames are skipped (``camera_info rejected``). The pose comes from a
``PoseStamped`` topic or from ``/tf`` + ``/tf_static`` (``world_frame`` -> ``camera_frame``,
interpolated). A message that cannot be decoded, a frame that does not validate, or an anchor
without partners is skipped and counted in :attr:`BagFrameSource.stats` by reason; a bag that is
not closed is read by :mod:`octosplat.io.mcap_salvage`; a replay never raises for bad data.
"""

from __future__ import annotations

import logging
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.types import CameraIntrinsics, Frame, GroundTruth
from octosplat.io.bag_topics import BagTopics
from octosplat.io.mcap_salvage import SalvageReport, salvage_messages
from octosplat.io.ros_messages import (
    CAMERA_INFO,
    IMAGE,
    POSE_STAMPED,
    R_BODY_OPTICAL,
    TF_MESSAGE,
    decode_camera_model,
    decode_color,
    decode_confidence,
    decode_depth,
    decode_labels,
    decode_pose,
    decode_transform,
    peek_header_stamp,
    stamp_ns,
    typestore,
)
from octosplat.io.tf_tree import TfTree
from octosplat.io.undistort import Distortion, Undistorter

log = logging.getLogger(__name__)

__all__ = ["BagFrameSource", "ReplayStats", "inspect_bag", "read_bag"]


class _Source:
    """Messages of a bag in log-time order, from rosbags or, for a torn MCAP, the salvage scan."""

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag2 import Reader, ReaderError

        if not path.exists():
            raise FileNotFoundError(f"bag {path} does not exist")
        self.path = path
        self.salvage_files: list[Path] = []
        self.report = SalvageReport()
        self.topics: dict[str, str] = {}
        self.read_errors = 0
        try:
            with Reader(path) as reader:
                self.topics = {c.topic: c.msgtype for c in reader.connections}
        except (ReaderError, FileNotFoundError, OSError, ValueError) as e:
            files = sorted(path.glob("*.mcap")) if path.is_dir() else [path] if path.suffix == ".mcap" else []
            if not files:
                raise ValidationError("bag", f"{path}: {e}", "a readable rosbag2 or MCAP file") from None
            log.warning("bag %s is not closed (%s); salvaging its complete messages", path, e)
            self.salvage_files = files
            try:
                for _ in self._salvage(set()):
                    pass
            except ValueError as e2:
                raise ValidationError("bag", str(e2), "a rosbag2 or MCAP file") from None

    @property
    def salvaged(self) -> bool:
        return bool(self.salvage_files)

    def _salvage(self, wanted: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
        self.report = SalvageReport()
        for f in self.salvage_files:
            for topic, msgtype, t, raw in salvage_messages(f, self.report):
                if topic in wanted:
                    yield topic, msgtype, t, raw
        self.topics = dict(self.report.topics)

    def messages(self, wanted: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
        if self.salvaged:
            yield from self._salvage(wanted)
            return
        from rosbags.rosbag2 import Reader

        try:
            with Reader(self.path) as reader:
                conns = [c for c in reader.connections if c.topic in wanted]
                for c, t, raw in reader.messages(connections=conns):
                    yield c.topic, c.msgtype, t, raw
        except Exception as e:  # noqa: BLE001 - a damaged storage file ends the pass, not the run
            self.read_errors += 1
            log.warning("reading %s stopped early: %s: %s", self.path, type(e).__name__, e)


def inspect_bag(path: str | Path) -> dict[str, str]:
    """``{topic: message type}`` of a bag (closed or salvaged)."""
    return dict(_Source(Path(path)).topics)


# ----------------------------------------------------------------------------- replay


@dataclass
class ReplayStats:
    """What a replay produced and what it skipped.

    Attributes:
        frames: frames yielded.
        messages: messages read in the synchronisation pass.
        skipped: reason -> count of skipped messages (``"corrupt /camera/depth/image_raw"``) and
            frames (``"unmatched depth"``, ``"invalid frame.labels"``, ``"no pose"``); a message
            that is unreadable in the first pass is counted, and so is the frame it leaves
            without a partner.
        notes: reason -> count of non-fatal events (``"camera_info nearest"``,
            ``"confidence missing"``).
        salvaged: True when the bag was not closed and was read by the salvage scan.
        unread_bytes: torn tail left unread by the salvage scan.
    """

    frames: int = 0
    messages: int = 0
    skipped: Counter = field(default_factory=Counter)
    notes: Counter = field(default_factory=Counter)
    salvaged: bool = False
    unread_bytes: int = 0

    @property
    def total_skipped(self) -> int:
        """Sum of all skip counts."""
        return int(sum(self.skipped.values()))


_GT_ROLES = ("gt_labels", "gt_depth", "gt_instances")
"""Ground-truth images a frame needs all of to carry :class:`GroundTruth`."""
_GT_EXTRA_ROLES = ("gt_stuff", "gt_rgb", "gt_frame_id")
"""Optional ground truth, taken when present."""
_IMAGE_ROLES = ("color", "depth", "labels", "confidence", *_GT_ROLES, *_GT_EXTRA_ROLES)
_EXPECTED = {
    **{r: IMAGE for r in _IMAGE_ROLES},
    "camera_info": CAMERA_INFO,
    "pose": POSE_STAMPED,
    "tf": TF_MESSAGE,
    "tf_static": TF_MESSAGE,
}


class _Series:
    """Values keyed by header stamp (ns), sorted once, looked up by nearest stamp."""

    def __init__(self) -> None:
        self.items: list[tuple[int, Any]] = []
        self.stamps = np.zeros(0, dtype=np.int64)

    def add(self, stamp: int, value: Any) -> None:
        self.items.append((stamp, value))

    def finish(self) -> _Series:
        self.items.sort(key=lambda x: x[0])
        self.stamps = np.array([s for s, _ in self.items], dtype=np.int64)
        return self

    def __bool__(self) -> bool:
        return bool(self.items)

    def nearest(self, stamp: int, tol: int | None) -> Any:
        """The value whose stamp is nearest to ``stamp``, if within ``tol`` ns (None: any)."""
        if not self.items:
            return None
        i = int(np.searchsorted(self.stamps, stamp))
        best = min(
            (j for j in (i - 1, i) if 0 <= j < len(self.items)),
            key=lambda j: abs(int(self.stamps[j]) - stamp),
        )
        if tol is not None and abs(int(self.stamps[best]) - stamp) > tol:
            return None
        return self.items[best][1]


class BagFrameSource:
    """Frames replayed from a bag, with counts of what was skipped (see the module docstring).

    Iterating reads the bag twice: a first pass collects header stamps, intrinsics and poses
    (small messages only) and plans which messages form each frame; the second decodes only
    the images it needs, holding them only until their frame is complete. Each iteration starts
    over and resets :attr:`stats`.

    Args:
        path: a rosbag2 folder, an ``.mcap`` file, or an unclosed bag folder.
        topics: topic and frame names.
        sync_tolerance: seconds two header stamps may differ and still belong to one frame.
        pose_source: ``"pose"`` (PoseStamped topic), ``"tf"`` or ``"auto"`` (pose if present).
        camera_frame_is_optical: False when ``topics.camera_frame`` is a body frame (x forward,
            z up); the REP 103 optical rotation is then applied.
        tf_max_gap: largest gap (s) between two /tf samples that is interpolated.
        intrinsics: camera to use when the bag has no ``CameraInfo``.
    """

    def __init__(
        self,
        path: str | Path,
        topics: BagTopics | None = None,
        *,
        sync_tolerance: float = 0.015,
        pose_source: Literal["auto", "pose", "tf"] = "auto",
        camera_frame_is_optical: bool = True,
        tf_max_gap: float = 0.5,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        if not (np.isfinite(sync_tolerance) and sync_tolerance >= 0):
            raise ValidationError("sync_tolerance", sync_tolerance, "seconds >= 0")
        if pose_source not in ("auto", "pose", "tf"):
            raise ValidationError("pose_source", pose_source, "'auto', 'pose' or 'tf'")
        self.path = Path(path)
        self.topics = topics or BagTopics()
        self.tol = int(round(sync_tolerance * 1e9))
        self.pose_source = pose_source
        self.camera_frame_is_optical = camera_frame_is_optical
        self.tf_max_gap = tf_max_gap
        self.intrinsics = intrinsics
        self.stats = ReplayStats()
        self._source = _Source(self.path)

    # -- pass 1 -------------------------------------------------------------------------

    def _roles(self) -> dict[str, str]:
        t = self.topics
        named = {r: getattr(t, r) for r in (*_IMAGE_ROLES, "camera_info", "pose", "tf", "tf_static")}
        present = self._source.topics
        return {topic: role for role, topic in named.items() if topic and topic in present}

    def _scan(self, roles: dict[str, str]):
        ts = typestore()
        streams: dict[str, _Series] = defaultdict(_Series)
        infos, poses = _Series(), _Series()
        tree = TfTree(tolerance=self.tol / 1e9, max_gap=self.tf_max_gap)
        st = self.stats
        for ordinal, (topic, msgtype, _t, raw) in enumerate(self._source.messages(set(roles))):
            st.messages += 1
            role = roles[topic]
            if msgtype != _EXPECTED[role]:
                st.skipped[f"type {msgtype} on {topic}"] += 1
                continue
            try:
                if role in _IMAGE_ROLES:
                    streams[role].add(peek_header_stamp(raw), ordinal)
                elif role == "camera_info":
                    msg = ts.deserialize_cdr(raw, msgtype)
                    try:
                        model = decode_camera_model(msg)
                    except ValidationError as e:
                        st.skipped[f"invalid {e.field}"] += 1
                        self._info_rejected += 1
                        log.warning("camera_info at %d ns rejected: %s", stamp_ns(msg.header), e)
                        continue
                    infos.add(stamp_ns(msg.header), model)
                elif role == "pose":
                    msg = ts.deserialize_cdr(raw, msgtype)
                    if msg.header.frame_id.lstrip("/") not in ("", self.topics.world_frame):
                        st.skipped[f"pose in frame {msg.header.frame_id!r}"] += 1
                        continue
                    poses.add(stamp_ns(msg.header), decode_pose(msg.pose))
                else:
                    msg = ts.deserialize_cdr(raw, msgtype)
                    for tr in msg.transforms:
                        tree.add(
                            tr.header.frame_id,
                            tr.child_frame_id,
                            decode_transform(tr.transform),
                            stamp_ns(tr.header),
                            static=role == "tf_static",
                        )
            except Exception as e:  # noqa: BLE001 - any decoding failure of bad data is counted
                st.skipped[f"corrupt {topic}"] += 1
                log.debug("skipping message %d on %s: %s", ordinal, topic, e)
        for series in streams.values():
            series.finish()
        return streams, infos.finish(), poses.finish(), tree

    def _pose(self, stamp: int, source: str, poses, tree: TfTree) -> np.ndarray | None:
        if source == "pose":
            return poses.nearest(stamp, self.tol)
        T = tree.lookup(self.topics.world_frame, self.topics.camera_frame, stamp)
        if T is not None and not self.camera_frame_is_optical:
            fix = np.eye(4)
            fix[:3, :3] = R_BODY_OPTICAL
            T = T @ fix
        return T

    def _plan(self, roles: dict[str, str]):
        streams, infos, poses, tree = self._scan(roles)
        st = self.stats
        have = set(roles.values())
        source = self.pose_source
        if source == "auto":
            source = "pose" if "pose" in have else "tf"
        plans = []
        colour = streams.get("color")
        for stamp, ordinal in colour.items if colour else []:
            parts = {"color": ordinal}
            depth = streams["depth"].nearest(stamp, self.tol) if "depth" in streams else None
            if depth is None:
                st.skipped["unmatched depth"] += 1
                continue
            parts["depth"] = depth
            lab = streams["labels"].nearest(stamp, self.tol) if "labels" in streams else None
            if lab is not None:
                parts["labels"] = lab
                conf = streams["confidence"].nearest(stamp, self.tol) if "confidence" in streams else None
                if conf is not None:
                    parts["confidence"] = conf
            elif "labels" in streams:
                st.notes["no labels"] += 1
            gt = {r: streams[r].nearest(stamp, self.tol) for r in _GT_ROLES if r in streams}
            if len(gt) == len(_GT_ROLES) and all(v is not None for v in gt.values()):
                parts.update(gt)
                for r in _GT_EXTRA_ROLES:
                    extra = streams[r].nearest(stamp, self.tol) if r in streams else None
                    if extra is not None:
                        parts[r] = extra
            K = infos.nearest(stamp, self.tol)
            if K is None and infos:
                K = infos.nearest(stamp, None)
                st.notes["camera_info nearest"] += 1
            if K is None and self._info_rejected:
                st.skipped["camera_info rejected"] += 1  # never fall back to the configured camera
                continue
            if K is None and self.intrinsics is not None:
                K = (self.intrinsics, None)
            if K is None:
                st.skipped["no camera_info"] += 1
                continue
            T = self._pose(stamp, source, poses, tree)
            if T is None:
                st.skipped["no pose"] += 1
                continue
            plans.append((stamp, parts, K, T))
        return plans

    # -- pass 2 -------------------------------------------------------------------------

    def __iter__(self) -> Iterator[Frame]:
        self.stats = st = ReplayStats(salvaged=self._source.salvaged)
        self._info_rejected = 0
        self._undistorters: dict[tuple, Undistorter] = {}
        self._source.read_errors = 0
        roles = self._roles()
        if "color" not in roles.values():
            st.skipped["no colour topic"] += 1
            log.warning("bag %s has no colour topic %s", self.path, self.topics.color)
            return
        plans = self._plan(roles)
        needed: Counter = Counter(o for _, parts, _, _ in plans for o in parts.values())
        raw_by_ordinal: dict[int, tuple[str, bytes]] = {}
        nxt = 0
        for ordinal, (topic, _msgtype, _t, raw) in enumerate(self._source.messages(set(roles))):
            if ordinal in needed:
                raw_by_ordinal[ordinal] = (topic, raw)
            while nxt < len(plans) and all(o in raw_by_ordinal for o in plans[nxt][1].values()):
                frame = self._build(plans[nxt], raw_by_ordinal)
                for o in plans[nxt][1].values():
                    needed[o] -= 1
                    if needed[o] <= 0:
                        raw_by_ordinal.pop(o, None)
                nxt += 1
                if frame is not None:
                    st.frames += 1
                    yield frame
        if nxt < len(plans):
            st.skipped["incomplete at end of bag"] += len(plans) - nxt
        if self._source.read_errors:
            st.skipped["bag read error"] += self._source.read_errors
        st.unread_bytes = self._source.report.unread_bytes if self._source.salvaged else 0
        log.info("replayed %d frames from %s; skipped %s", st.frames, self.path, dict(st.skipped) or "none")

    def _build(self, plan, raws: dict[int, tuple[str, bytes]]) -> Frame | None:
        stamp, parts, (K, distortion), T = plan
        ts = typestore()
        st = self.stats
        decoded: dict[str, np.ndarray] = {}
        decoders = {
            "color": decode_color,
            "depth": decode_depth,
            "labels": decode_labels,
            "confidence": decode_confidence,
            "gt_labels": decode_labels,
            "gt_depth": decode_depth,
            "gt_instances": decode_labels,
            "gt_stuff": decode_labels,
            "gt_rgb": decode_color,
            "gt_frame_id": decode_labels,
        }
        for role, ordinal in parts.items():
            topic, raw = raws[ordinal]
            try:
                decoded[role] = decoders[role](ts.deserialize_cdr(raw, IMAGE))
            except ValidationError as e:
                st.skipped[f"invalid {e.field}"] += 1
                return None
            except Exception as e:  # noqa: BLE001 - corrupt CDR raises many kinds of errors
                st.skipped[f"corrupt {topic}"] += 1
                log.debug("corrupt message on %s: %s", topic, e)
                return None
        labels, conf = decoded.get("labels"), decoded.get("confidence")
        if labels is not None and conf is None:
            conf = np.ones(labels.shape, dtype=np.float32)
            st.notes["confidence missing"] += 1
        gt = None
        try:
            if distortion is not None:
                decoded = self._undistorted(decoded, K, distortion)
                labels, conf = decoded.get("labels"), decoded.get("confidence")
                if labels is not None and conf is None:
                    conf = np.ones(labels.shape, dtype=np.float32)
            if "gt_labels" in decoded:
                gt = self._ground_truth(decoded)
            return Frame(
                rgb=decoded["color"],
                depth=decoded["depth"],
                intrinsics=K,
                T_world_cam=T,
                timestamp=stamp / 1e9,
                labels=labels,
                confidence=conf,
                ground_truth=gt,
                frame_id=int(decoded["gt_frame_id"].ravel()[0]) if "gt_frame_id" in decoded else st.frames,
                extras={"stamp_ns": stamp},
            )
        except ValidationError as e:
            st.skipped[f"invalid {e.field}"] += 1
            log.debug("frame at %d ns rejected: %s", stamp, e)
            return None

    def _undistorted(
        self, decoded: dict[str, np.ndarray], K: CameraIntrinsics, distortion: Distortion
    ) -> dict[str, np.ndarray]:
        """The decoded images resampled to the pinhole camera ``K`` (colour bilinear, the rest nearest)."""
        key = (K.width, K.height, K.fx, K.fy, K.cx, K.cy, distortion)
        und = self._undistorters.get(key)
        if und is None:
            und = self._undistorters[key] = Undistorter(K, distortion)
        out = dict(decoded)
        for role, a in decoded.items():
            if role in ("color", "gt_rgb"):
                out[role] = und.bilinear(a, f"{role}")
            elif role != "gt_frame_id":
                out[role] = und.nearest(a, f"{role}")
        self.stats.notes[f"undistorted {distortion.model}"] += 1
        return out

    @staticmethod
    def _ground_truth(decoded: dict[str, np.ndarray]) -> GroundTruth:
        shape = decoded["color"].shape[:2]
        for role in ("gt_labels", "gt_instances", "gt_depth", "gt_stuff", "gt_rgb"):
            if role in decoded and decoded[role].shape[:2] != shape:
                raise ValidationError(
                    f"frame.ground_truth.{role[3:]}", f"shape {decoded[role].shape}", f"{shape}"
                )
        stuff = decoded.get("gt_stuff")
        return GroundTruth(
            decoded["gt_labels"],
            decoded["gt_instances"],
            decoded["gt_depth"],
            stuff=None if stuff is None else stuff.astype(bool),
            rgb=decoded.get("gt_rgb"),
        )


def read_bag(path: str | Path, topics: BagTopics | None = None, **options: Any) -> Iterator[Frame]:
    """Frames of a bag, validated and synchronised (options as :class:`BagFrameSource`).

    Use :class:`BagFrameSource` directly to read the skip counts afterwards.
    """
    return iter(BagFrameSource(path, topics, **options))
