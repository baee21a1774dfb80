"""Wire soak benchmark: a sustained 30 Hz 640x480 RGB-D stream into the mapper's Zenoh transport.

Run: ``python benchmarks/bench_wire_soak.py [--seconds 60] [--rate 30] [--consume-ms 0]``.

The publisher process of ``bench_wire_latency.py`` (the bridge's stand-in on a loopback TCP port)
streams for ``--seconds``; this process runs the mapper's
:class:`~octosplat.transport.zenoh_transport.ZenohTransport` and takes every frame from its queue
(``--consume-ms``: time spent on each frame, a slower mapper, so that newest-wins drops show).
Every second it samples the resident memory (RSS) of both processes. Printed: frames sent,
received and lost, the transport's counters (drops and rejects, as ``metrics.json`` records
them), the receiver's RSS first / last / peak and its least-squares slope (MiB per minute, over
the whole run and after the first ``--settle`` seconds: a flat memory has a slope near 0), and
the publish-to-queue latency per 10 s window. Not a test: CI does not run it. On a shared
machine the times include waiting for a core; the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_wire_latency import (  # noqa: E402
    TARGET_MS,
    free_port,
    latencies_ms,
    percentile,
    publisher_result,
    receiver,
    start_publisher,
)

MIB = 2**20


def slope_mib_per_min(samples: list[tuple[float, int, int]], after: float = 0.0) -> float:
    """Least-squares slope of the receiver's RSS (MiB per minute) over samples taken ``after``
    seconds or later; ``samples`` are ``(seconds, receiver RSS, publisher RSS)``."""
    pts = [(t, rss / MIB) for t, rss, _ in samples if t >= after]
    if len(pts) < 2:
        return float("nan")
    mt = statistics.fmean(t for t, _ in pts)
    mr = statistics.fmean(r for _, r in pts)
    var = sum((t - mt) ** 2 for t, _ in pts)
    return 60.0 * sum((t - mt) * (r - mr) for t, r in pts) / var


def sample_rss(pub_pid: int, samples: list, stop: threading.Event, every: float = 1.0) -> None:
    """Append ``(seconds, receiver RSS, publisher RSS)`` every ``every`` s until ``stop``."""
    import psutil

    me, pub = psutil.Process(), psutil.Process(pub_pid)
    t0 = time.monotonic()
    while not stop.is_set():
        try:
            pub_rss = pub.memory_info().rss
        except psutil.Error:  # the publisher has exited
            pub_rss = 0
        samples.append((time.monotonic() - t0, me.memory_info().rss, pub_rss))
        stop.wait(every)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="stream length (default 60)")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second published (default 30)")
    p.add_argument(
        "--consume-ms", type=float, default=0.0, help="time the mapper spends per frame (default 0)"
    )
    p.add_argument("--settle", type=float, default=10.0, help="seconds left out of the settled RSS slope")
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv)

    port = free_port()
    pub = start_publisher(port, 0, args.rate, False, seconds=args.seconds)
    mapper = receiver(port)
    samples: list[tuple[float, int, int]] = []
    stop = threading.Event()
    received: list[tuple[int, int]] = []
    try:
        first = mapper.next_frame(timeout=40.0)  # the stream has started: sample from here
        if first is not None:
            received.append((first.extras["stamp_ns"], time.time_ns()))
        sampler = threading.Thread(target=sample_rss, args=(pub.pid, samples, stop), daemon=True)
        sampler.start()
        while first is not None:
            frame = mapper.next_frame(timeout=3.0)
            if frame is None:
                break
            received.append((frame.extras["stamp_ns"], time.time_ns()))
            if args.consume_ms:
                time.sleep(args.consume_ms / 1e3)
        sent = publisher_result(pub, timeout=args.seconds + 60.0)
    finally:
        stop.set()
        mapper.close()
        if pub.poll() is None:
            pub.kill()
    counters = mapper.counters
    published = sent.pop("published")
    if not received or len(samples) < 2:
        print(f"nothing measured (received {len(received)}; counters {counters})")
        return 1
    lat = latencies_ms(received, published)
    t_pub, t_first = dict(published), published[0][1]
    windows: dict[int, list[float]] = {}
    for stamp, t_recv in received:
        if stamp in t_pub:
            window = min(int((t_pub[stamp] - t_first) // 10**10), int(args.seconds // 10 - 1e-9)) * 10
            windows.setdefault(window, []).append((t_recv - t_pub[stamp]) / 1e6)
    rss = [r / MIB for _, r, _ in samples]
    report = {
        "seconds": args.seconds,
        "rate_hz": args.rate,
        "consume_ms": args.consume_ms,
        "frames_sent": sent["sent"],
        "slots_skipped": sent["skipped"],
        "frames_received": len(received),
        "frames_lost": sent["sent"] - len(received),
        "counters": counters,
        "rss_mib": {
            "first": rss[0],
            "last": rss[-1],
            "peak": max(rss),
            "slope_per_min": slope_mib_per_min(samples),
            "slope_per_min_settled": slope_mib_per_min(samples, after=args.settle),
            "samples": len(samples),
        },
        "publisher_rss_mib": {"first": samples[0][2] / MIB, "peak": max(s[2] for s in samples) / MIB},
        "latency_ms": {"median": statistics.median(lat), "p95": percentile(lat, 95), "max": max(lat)},
        "latency_ms_per_10s": {
            str(w): {"median": statistics.median(v), "p95": percentile(v, 95)}
            for w, v in sorted(windows.items())
        },
        "loadavg": os.getloadavg(),
        "cpus": os.cpu_count(),
    }
    r = report["rss_mib"]
    print(f"wire soak: 640x480 RGB-D at {args.rate:g} Hz for {args.seconds:g} s over Zenoh tcp loopback")
    print(
        f"  frames: {sent['sent']} sent ({sent['skipped']} slots skipped by a late publisher), "
        f"{len(received)} received, {report['frames_lost']} lost"
    )
    print(f"  transport counters: {counters}")
    print(
        f"  receiver RSS: first {r['first']:.1f} MiB, last {r['last']:.1f} MiB, peak {r['peak']:.1f} MiB; "
        f"slope {r['slope_per_min']:+.2f} MiB/min "
        f"(after {args.settle:g} s: {r['slope_per_min_settled']:+.2f})"
    )
    lm = report["latency_ms"]
    print(
        f"  latency: median {lm['median']:.2f} ms, p95 {lm['p95']:.2f} ms, max {lm['max']:.2f} ms "
        f"(p95 / {TARGET_MS:g} ms target: {lm['p95'] / TARGET_MS:.2f})"
    )
    for w, v in report["latency_ms_per_10s"].items():
        print(f"    {w:>4} s+: median {v['median']:.2f} ms, p95 {v['p95']:.2f} ms")
    print(f"  load average {report['loadavg'][0]:.2f} on {report['cpus']} CPUs")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
