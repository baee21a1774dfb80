"""The mapper's products as standard ROS 2 messages: fruit table, fruit point cloud, status.

What a transport publishes back for ROS 2 tools (rviz, ``ros2 topic echo``) once a run has
mapped something (topics in :class:`~octosplat.transport.assembly.CameraStreamConfig`):

* fruit table, ``std_msgs/msg/String``: JSON ``{"count": K, "fruits": [row, ...]}``, one row per
  fruit with the columns of ``fruits.csv`` (centroid metres in the world frame, volume m^3, ...);
* fruit points, ``sensor_msgs/msg/PointCloud2``: the reconstructed fruit points, fields
  ``x, y, z`` float32 little-endian, unorganised (height 1), in the world frame;
* status, ``std_msgs/msg/String``: JSON with at least ``"state"`` (``"moving"`` while the arm goes
  to a viewpoint, ``"done"`` when the run's outputs are written).

Encoding and decoding go through rosbags' Jazzy typestore, like the camera messages.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.io.ros_messages import typestore

STRING = "std_msgs/msg/String"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
POINT_FIELD_FLOAT32 = 7
"""``sensor_msgs/PointField.FLOAT32``."""


def _header(stamp: int, frame_id: str) -> Any:
    ts = typestore()
    sec, nsec = divmod(int(stamp), 1_000_000_000)
    Time = ts.types["builtin_interfaces/msg/Time"]
    return ts.types["std_msgs/msg/Header"](stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id)


def cdr(msg: Any) -> bytes:
    """CDR bytes of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def string_msg(text: str) -> Any:
    """A ``std_msgs/String``."""
    return typestore().types[STRING](data=str(text))


def decode_string(raw: bytes) -> str:
    """The text of a CDR ``std_msgs/String``."""
    return str(typestore().deserialize_cdr(raw, STRING).data)


def point_cloud2_msg(points: np.ndarray, stamp: int, frame_id: str) -> Any:
    """A ``sensor_msgs/PointCloud2`` of ``points`` [N, 3] (metres) as float32 x, y, z.

    Raises:
        ValidationError: naming ``points`` when it is not [N, 3] finite.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.size == 0:
        p = p.reshape(0, 3)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValidationError("points", f"shape {p.shape}", "[N, 3] finite metres")
    ts = typestore()
    Field = ts.types["sensor_msgs/msg/PointField"]
    fields = [Field(name=n, offset=4 * i, datatype=POINT_FIELD_FLOAT32, count=1) for i, n in enumerate("xyz")]
    data = np.ascontiguousarray(p, dtype="<f4").reshape(-1).view(np.uint8)
    return ts.types[POINT_CLOUD2](
        header=_header(stamp, frame_id),
        height=1,
        width=len(p),
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(p),
        data=data,
        is_dense=True,
    )


def decode_point_cloud2(raw: bytes) -> np.ndarray:
    """[N, 3] float64 x, y, z of a CDR ``sensor_msgs/PointCloud2`` with float32 x, y, z fields.

    Raises:
        ValidationError: naming ``point_cloud.fields`` when x, y or z is missing or not float32.
    """
    msg = typestore().deserialize_cdr(raw, POINT_CLOUD2)
    offsets = {f.name: int(f.offset) for f in msg.fields if int(f.datatype) == POINT_FIELD_FLOAT32}
    if not all(n in offsets for n in "xyz"):
        raise ValidationError("point_cloud.fields", [f.name for f in msg.fields], "float32 x, y and z")
    n, step = int(msg.width) * int(msg.height), int(msg.point_step)
    data = np.asarray(msg.data, dtype=np.uint8)[: n * step].reshape(n, step)
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    cols = [np.ascontiguousarray(data[:, offsets[k] : offsets[k] + 4]).view(dtype)[:, 0] for k in "xyz"]
    return np.stack(cols, axis=1).astype(np.float64)


def fruit_table_json(rows: list[dict[str, Any]]) -> str:
    """The fruit table message's JSON text of ``fruits.csv`` rows."""
    clean = [{k: (v.item() if isinstance(v, np.generic) else v) for k, v in r.items()} for r in rows]
    return json.dumps({"count": len(clean), "fruits": clean})


def publish_run_products(
    transport: Any, fruit_rows: list[dict], fruit_points: np.ndarray, metrics: dict
) -> None:
    """Publish a finished run's fruit table, fruit points and a ``done`` status through
    ``transport`` when it can (``publish_products``); any other transport is left alone."""
    publish = getattr(transport, "publish_products", None)
    if publish is None:
        return
    status = {
        "state": "done",
        "viewpoints": metrics.get("viewpoints"),
        "fruit_count": metrics.get("fruit_count"),
        "num_gaussians": metrics.get("num_gaussians"),
    }
    publish(fruit_rows, fruit_points, status)


def transport_counters(transport: Any) -> dict[str, int]:
    """Frames received, dropped and rejected by ``transport`` (empty for one that counts none).

    Keys: ``frames`` (complete frames assembled), ``frames_dropped`` (complete frames dropped
    because the consumer fell behind), ``incomplete_dropped`` (stamps that never got every
    message), ``rejected`` (corrupt messages and frames that failed validation), and the
    individual ``corrupt ...`` / ``invalid ...`` reasons.
    """
    stats = getattr(transport, "stats", None)
    out: dict[str, int] = {}
    if stats is not None:
        out = {k: int(v) for k, v in sorted(dict(stats).items())}
        out["rejected"] = sum(v for k, v in out.items() if k.startswith(("corrupt", "invalid")))
        for key in ("frames", "frames_dropped", "incomplete_dropped"):
            out.setdefault(key, 0)
    elif hasattr(transport, "dropped"):
        out["frames_dropped"] = int(transport.dropped)
    return out
