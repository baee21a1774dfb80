"""Wire latency benchmark: a 640x480 RGB-D frame from publish to assembled in the mapper's queue.

Run: ``python benchmarks/bench_wire_latency.py [--frames 200] [--rate 30] [--encode]``.

A publisher process stands in for the robot's bridge: it listens on a loopback TCP port and puts
the four camera messages of each frame (``rgb8`` colour, ``32FC1`` depth, camera info, pose; ROS 2
CDR, 2.1 MB a frame) at ``--rate`` Hz, stamped on a fixed grid as a camera's capture times are.
The messages are encoded once and only their header stamp is rewritten, as a bridge forwards
bytes it already has; ``--encode`` encodes every frame from arrays instead, as ``octosplat
sim-robot`` does, and counts that time too. The publisher notes when it starts each frame
(``CLOCK_REALTIME``, ns). This process runs the mapper's
:class:`~octosplat.transport.zenoh_transport.ZenohTransport` and waits on ``next_frame``: the
latency of a frame is the time it comes out of the transport's queue, assembled, decoded and
validated, minus its publish time. After ``--warmup`` unmeasured frames, the median, 95th
percentile and maximum of ``--frames`` frames are printed with their ratio to the 20 ms target
(below 1: met). Both processes share one clock; on a shared machine the times include waiting
for a core, so the load average is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import struct
import subprocess
import sys
import time
from typing import Any

TARGET_MS = 20.0
H, W = 480, 640


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vga_frame(seed: int = 0) -> Any:
    """A 640x480 RGB-D frame: random colour, depth 0.3-2 m (float32), a camera 0.6 m up."""
    import numpy as np

    from octosplat.core.geometry import look_at
    from octosplat.core.types import CameraIntrinsics, Frame

    rng = np.random.default_rng(seed)
    return Frame(
        rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 2.0, (H, W)).astype(np.float32),
        intrinsics=CameraIntrinsics(W, H, 600.0, 600.0, W / 2, H / 2),
        T_world_cam=look_at([0.0, -0.5, 0.6], [0.0, 0.0, 0.5]),
        timestamp=1.0,
    )


def encoded_messages(frame: Any, stamp: int) -> list[tuple[str, bytearray]]:
    """``(topic, CDR bytes)`` of the camera messages of ``frame`` with header stamp ``stamp`` (ns)."""
    from octosplat.io.bag_topics import BagTopics
    from octosplat.io.ros_messages import frame_messages, typestore
    from octosplat.transport.assembly import ROLES

    topics = BagTopics()
    wanted = {getattr(topics, r) for r in ROLES}
    ts = typestore()
    return [
        (t, bytearray(ts.serialize_cdr(m, m.__msgtype__)))
        for t, m in frame_messages(frame, topics, stamp)
        if t in wanted
    ]


def set_stamp(raw: bytearray, stamp: int) -> None:
    """Rewrite the header stamp (ns) of a little-endian CDR message whose first field is a Header."""
    sec, nsec = divmod(stamp, 1_000_000_000)
    raw[4:12] = struct.pack("<iI", sec, nsec)


def publish(port: int, count: int, rate: float, encode: bool, seconds: float | None = None) -> dict[str, Any]:
    """Listen on ``tcp/127.0.0.1:port`` and publish ``count`` frames (or for ``seconds``) at
    ``rate`` Hz once the four camera keys have a subscriber.

    Stamps lie on a fixed grid, one period apart, as a camera's capture times do; a slot the
    publisher is more than half a period late for is skipped (counted), so no two frames ever fall
    within the assembler's sync tolerance, however busy the machine.

    Returns:
        ``sent`` frames, ``skipped`` slots, the put time per frame (``put_ms`` median and max),
        and ``published``: ``[stamp, publish time]`` per frame (ns, ``CLOCK_REALTIME``; taken just
        before the first put, or before encoding with ``encode``).
    """
    import zenoh

    from octosplat.transport.zenoh_transport import open_session, topic_key

    session = open_session("peer", [], [f"tcp/127.0.0.1:{port}"])
    frame = vga_frame()
    template = encoded_messages(frame, 0)
    pubs = {
        t: session.declare_publisher(topic_key("", t), congestion_control=zenoh.CongestionControl.BLOCK)
        for t, _ in template
    }
    deadline = time.monotonic() + 30.0
    while not all(p.matching_status.matching for p in pubs.values()):
        if time.monotonic() > deadline:
            raise SystemExit("publisher: no subscriber within 30 s")
        time.sleep(0.01)
    time.sleep(0.5)  # let every subscription settle
    period = 1.0 / rate
    put_ms: list[float] = []
    published: list[list[int]] = []
    skipped, slot = 0, 0
    mono0, wall0 = time.monotonic(), time.time_ns()
    while (len(published) < count) if seconds is None else (time.monotonic() - mono0 < seconds):
        due = mono0 + slot * period
        now = time.monotonic()
        if now - due > 0.5 * period:
            slot, skipped = slot + 1, skipped + 1
            continue
        if now < due:
            time.sleep(due - now)
        stamp = wall0 + round(slot * period * 1e9)
        slot += 1
        t0, t_pub = time.perf_counter(), time.time_ns()
        if encode:
            msgs = encoded_messages(frame, stamp)
        else:
            msgs = template
            for _, raw in msgs:
                set_stamp(raw, stamp)
            t0, t_pub = time.perf_counter(), time.time_ns()
        for topic, raw in msgs:
            pubs[topic].put(bytes(raw))
        put_ms.append((time.perf_counter() - t0) * 1e3)
        published.append([stamp, t_pub])
    time.sleep(1.0)  # let the last frame drain before the session closes
    for p in pubs.values():
        p.undeclare()
    session.close()
    return {
        "sent": len(published),
        "skipped": skipped,
        "put_ms_median": statistics.median(put_ms),
        "put_ms_max": max(put_ms),
        "published": published,
    }


def latencies_ms(received: list[tuple[int, int]], published: list[list[int]]) -> list[float]:
    """Publish-to-queue latency (ms) of each received ``(stamp, time taken from the queue)``,
    in arrival order, against the publisher's ``[stamp, publish time]`` list."""
    t_pub = {stamp: t for stamp, t in published}
    return [(t - t_pub[stamp]) / 1e6 for stamp, t in received if stamp in t_pub]


def start_publisher(
    port: int, count: int, rate: float, encode: bool, seconds: float | None = None
) -> subprocess.Popen:
    """This script in ``--publish`` mode, in a new process; its result is a JSON line on stdout."""
    cmd = [
        sys.executable,
        os.path.abspath(__file__),
        "--publish",
        str(port),
        "--frames",
        str(count),
        "--rate",
        str(rate),
    ]
    if encode:
        cmd.append("--encode")
    if seconds is not None:
        cmd += ["--seconds", str(seconds)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)


def publisher_result(proc: subprocess.Popen, timeout: float) -> dict[str, Any]:
    """The publisher's JSON result (it exits once it has sent everything)."""
    out, _ = proc.communicate(timeout=timeout)
    if proc.returncode != 0:
        raise SystemExit(f"publisher failed (exit {proc.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def receiver(port: int, **config: Any) -> Any:
    """The mapper's Zenoh transport connected to the publisher on ``port``."""
    from octosplat.transport.zenoh_transport import ZenohTransport

    return ZenohTransport(ZenohTransport.Config(connect=[f"tcp/127.0.0.1:{port}"], **config))


def percentile(values: list[float], q: float) -> float:
    """The ``q``-th percentile (0-100) of ``values``, linearly interpolated."""
    import numpy as np

    return float(np.percentile(np.asarray(values), q))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=200, help="measured frames (default 200)")
    p.add_argument("--warmup", type=int, default=20, help="unmeasured frames first (default 20)")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second published (default 30)")
    p.add_argument("--encode", action="store_true", help="encode every frame from arrays in the publisher")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument("--publish", type=int, metavar="PORT", help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.publish is not None:
        print(
            json.dumps(publish(args.publish, args.frames, args.rate, args.encode, args.seconds)), flush=True
        )
        return 0

    port = free_port()
    total = args.warmup + args.frames
    # frames the assembler never completes are not measured: publish a margin beyond ``total``
    pub = start_publisher(port, total + max(20, total // 2), args.rate, args.encode)
    mapper = receiver(port)
    received: list[tuple[int, int]] = []
    try:
        while len(received) < total:
            frame = mapper.next_frame(timeout=40.0 if not received else 3.0)
            if frame is None:
                break
            received.append((frame.extras["stamp_ns"], time.time_ns()))
        counters = mapper.counters
        mapper.close()  # before the publisher's margin: nothing more is counted
        sent = publisher_result(pub, timeout=60.0)
    finally:
        mapper.close()
        if pub.poll() is None:
            pub.kill()
    published = sent.pop("published")
    latencies = latencies_ms(received, published)
    last = max((stamp for stamp, _ in received), default=0)
    offered = sum(1 for stamp, _ in published if stamp <= last)  # published while it listened
    measured = latencies[args.warmup :]
    if not measured:
        print(f"no frame measured (received {len(received)} of {total}; counters {counters})")
        return 1
    med, p95 = statistics.median(measured), percentile(measured, 95)
    report = {
        "frames_measured": len(measured),
        "frames_sent": offered,
        "frames_lost": offered - len(received),
        "frames_received": len(received),
        "latency_ms": {"median": med, "p95": p95, "max": max(measured), "min": min(measured)},
        "target_ms": TARGET_MS,
        "ratio_median": med / TARGET_MS,
        "ratio_p95": p95 / TARGET_MS,
        "publisher": sent,
        "counters": counters,
        "mode": "encode every frame" if args.encode else "pre-encoded CDR, stamp rewritten",
        "rate_hz": args.rate,
        "loadavg": os.getloadavg(),
        "cpus": os.cpu_count(),
    }
    print(f"wire latency, 640x480 RGB-D over Zenoh tcp loopback ({report['mode']}, {args.rate:g} Hz)")
    print(
        f"  frames: {len(measured)} measured, {len(received)} of {offered} sent received "
        f"({offered - len(received)} missed: incomplete or dropped, see the counters)"
    )
    print(
        f"  publish -> assembled in queue: median {med:.2f} ms, p95 {p95:.2f} ms, max {max(measured):.2f} ms"
    )
    print(f"  ratio to the {TARGET_MS:g} ms target: median {med / TARGET_MS:.2f}, p95 {p95 / TARGET_MS:.2f}")
    print(
        f"  publisher put per frame: median {sent['put_ms_median']:.2f} ms; slots skipped {sent['skipped']}"
    )
    print(f"  transport counters: {counters}")
    print(f"  load average {report['loadavg'][0]:.2f} on {report['cpus']} CPUs")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
