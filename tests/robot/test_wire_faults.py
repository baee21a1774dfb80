"""Faults on the wire, over real Zenoh sessions on loopback with ``octosplat sim-robot`` and
``octosplat run`` in their own processes: the robot killed mid-mission (back again, or never),
corrupt, truncated, duplicated and out-of-order camera messages beside a good robot, and a goal
the robot never reaches."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from wire_procs import Proc, free_port, metrics, port_is_free, start_mapper, start_robot

zenoh = pytest.importorskip("zenoh")

VIEWPOINTS = 3  # wire_procs.SMALL
DEADLINE_S = 300  # any one process; it is killed beyond it


@pytest.mark.slow
def test_a_killed_robot_that_comes_back_lets_the_mission_finish(tmp_path):
    port = free_port()
    robot = start_robot(port)
    mapper = start_mapper(tmp_path / "run", port, "robot.executor.robot_timeout_s=120")
    second = None
    try:
        assert robot.err.wait_for("goal 1: frame", DEADLINE_S), robot.report() + mapper.report()
        robot.kill()  # SIGKILL: no goodbye on the wire
        assert mapper.err.wait_for("waiting for the robot", 120), mapper.report()
        assert mapper.popen.poll() is None  # it waits, it does not give up
        second = start_robot(port)
        assert mapper.wait(DEADLINE_S) == 0, mapper.report()
        assert second.wait(60) == 0, second.report()
    finally:
        for p in (robot, mapper, second):
            if p is not None:
                p.kill()
    assert "robot back after" in mapper.err.text()
    m = metrics(tmp_path / "run")
    assert m["viewpoints"] == VIEWPOINTS
    # what the first robot published before it died and what the second one published add up
    second_out = second.out.text()
    published = int(second_out.split("sim-robot: ")[1].split(" frame(s)")[0])
    # the first robot's frame may die with it; no goal is lost or sent twice
    assert published in (VIEWPOINTS - 1, VIEWPOINTS), mapper.report() + second.report()
    assert m["failed_motions"] == 0 and m["transport"]["frames"] == VIEWPOINTS, m["transport"]
    assert port_is_free(port)


@pytest.mark.slow
def test_a_robot_that_never_comes_back_stops_the_run_resumably(tmp_path):
    port, mapper_port = free_port(), free_port()
    out = tmp_path / "run"
    timeout_s = 6.0
    robot = start_robot(port)
    mapper = start_mapper(
        out,
        port,
        f"robot.executor.robot_timeout_s={timeout_s}",
        f'transport.listen=["tcp/127.0.0.1:{mapper_port}"]',
    )
    try:
        assert robot.err.wait_for("goal 2: frame", DEADLINE_S), robot.report() + mapper.report()
        robot.kill()
        t_kill = time.monotonic()
        rc = mapper.wait(DEADLINE_S)
        waited = time.monotonic() - t_kill
    finally:
        robot.kill()
        mapper.kill()
    assert rc == 2, mapper.report()
    # it waited the configured time, then stopped (slack: the frame in hand is mapped first)
    assert timeout_s <= waited <= timeout_s + 60, waited
    last = mapper.err.text().strip().splitlines()[-1]
    assert last.startswith("error: robot lost: nothing subscribed to the joint goals for 6 s"), last
    assert last.endswith(f"octosplat run --resume {out}"), last
    assert "waiting for the robot" in mapper.err.text()
    assert port_is_free(mapper_port)
    assert not (out / "metrics.json").exists()  # no outputs of an unfinished mission

    from octosplat.io.checkpoint import CheckpointDir, read_checkpoint_meta

    latest = CheckpointDir(out / "checkpoints").latest()
    assert latest is not None
    done = read_checkpoint_meta(latest)["viewpoints"]
    assert 1 <= done < VIEWPOINTS

    # the robot is back: the resumed run does the rest of the mission
    robot = start_robot(port)
    resumed = Proc(["run", "--resume", str(out), "--no-progress"])
    try:
        assert resumed.wait(DEADLINE_S) == 0, resumed.report()
        assert robot.wait(60) == 0, robot.report()
    finally:
        robot.kill()
        resumed.kill()
    assert metrics(out)["viewpoints"] == VIEWPOINTS
    assert f"{VIEWPOINTS - done} frame(s) published" in robot.out.text()


class _Saboteur:
    """A second session on the robot's router that spoils the robot's camera stream on its own
    keys: per message a truncated copy, a cut header and random bytes; per new frame, the previous
    frame again (a duplicate, same stamp) and re-stamped 0.1 s earlier (older than the last one
    the mapper took)."""

    def __init__(self, endpoint: str) -> None:
        from octosplat.io.bag_topics import BagTopics
        from octosplat.transport.assembly import ROLES

        zc = zenoh.Config()
        zc.insert_json5("mode", '"client"')
        zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
        zc.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(zc)
        self.keys = {getattr(BagTopics(), r).strip("/"): r for r in ROLES}
        self.rng = np.random.default_rng(0)
        self.lock = threading.Lock()
        self.frames: dict[int, dict[str, bytes]] = {}
        self.last_stamp: int | None = None
        self.sent = {"spoiled": 0, "duplicates": 0, "stale": 0}
        self._subs = [self.session.declare_subscriber(k, self._on) for k in self.keys]
        self._work: list[tuple[str, bytes]] = []
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on(self, sample) -> None:  # a Zenoh thread: hand over
        if sample.attachment is not None:
            return  # one of ours
        with self.lock:
            self._work.append((str(sample.key_expr), sample.payload.to_bytes()))
        self._wake.set()

    def _put(self, key: str, raw: bytes) -> None:
        self.session.put(key, raw, attachment=b"saboteur")

    def _run(self) -> None:
        from octosplat.io.ros_messages import peek_header_stamp

        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            with self.lock:
                work, self._work = self._work, []
            for key, raw in work:
                self._put(key, raw[: len(raw) // 2])
                self._put(key, raw[:7])
                self._put(key, self.rng.integers(0, 256, 64, dtype=np.uint8).tobytes())
                self.sent["spoiled"] += 1
                stamp = peek_header_stamp(raw)
                if self.last_stamp is not None and stamp != self.last_stamp:
                    previous = self.frames[self.last_stamp]
                    for k, r in previous.items():
                        self._put(k, r)
                    self.sent["duplicates"] += 1
                    for k, r in previous.items():
                        self._put(k, _restamped(r, self.keys[k], -100_000_000))
                    self.sent["stale"] += 1
                    self.frames.pop(self.last_stamp)
                self.frames.setdefault(stamp, {})[key] = raw
                self.last_stamp = stamp

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for s in self._subs:
            s.undeclare()
        self.session.close()


def _restamped(raw: bytes, role: str, shift_ns: int) -> bytes:
    from octosplat.io.ros_messages import typestore
    from octosplat.transport.assembly import ROLES

    ts = typestore()
    msg = ts.deserialize_cdr(raw, ROLES[role][0])
    t = msg.header.stamp
    sec, nsec = divmod(int(t.sec) * 1_000_000_000 + int(t.nanosec) + shift_ns, 1_000_000_000)
    t.sec, t.nanosec = sec, nsec
    return bytes(ts.serialize_cdr(msg, msg.__msgtype__))


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    """The mission beside a saboteur, with a robot that ignores its second goal."""
    out = tmp_path_factory.mktemp("faulty") / "run"
    port = free_port()
    robot = start_robot(port, "--ignore-goal", "2")
    saboteur = _Saboteur(f"tcp/127.0.0.1:{port}")
    mapper = start_mapper(out, port, "robot.executor.timeout_s=6")
    try:
        rc = mapper.wait(DEADLINE_S)
        robot_rc = robot.wait(60)
    finally:
        mapper.kill()
        robot.kill()
        saboteur.close()
    return {
        "rc": rc,
        "robot_rc": robot_rc,
        "mapper": mapper,
        "robot": robot,
        "out": out,
        "sent": saboteur.sent,
    }


@pytest.mark.slow
def test_corrupt_and_truncated_messages_are_counted_per_topic_and_never_stop_the_run(faulty_run):
    from octosplat.transport.assembly import ROLES

    assert faulty_run["rc"] == 0, faulty_run["mapper"].report()
    m = metrics(faulty_run["out"])
    t = m["transport"]
    assert m["viewpoints"] == VIEWPOINTS
    assert faulty_run["sent"]["spoiled"] >= 6 * VIEWPOINTS
    for role in ROLES:  # every camera topic was spoiled: three bad copies per message
        assert t[f"corrupt {role}"] >= 3 * VIEWPOINTS, (role, t)
    assert t["rejected"] == sum(v for k, v in t.items() if k.startswith("corrupt "))
    assert t["frames"] == VIEWPOINTS  # every good frame made it in spite of its spoiled copies
    err = faulty_run["mapper"].err.text()
    assert "message rejected (corrupt color" in err and "transport dropped or rejected frames" in err


@pytest.mark.slow
def test_duplicated_and_older_frames_are_dropped_and_counted(faulty_run):
    assert faulty_run["rc"] == 0, faulty_run["mapper"].report()
    t = metrics(faulty_run["out"])["transport"]
    sent = faulty_run["sent"]
    assert sent["duplicates"] >= VIEWPOINTS - 1 and sent["stale"] >= VIEWPOINTS - 1
    assert t["duplicate_frames"] == sent["duplicates"], t
    assert t["stale_frames"] == sent["stale"], t
    assert t["frames"] == VIEWPOINTS


@pytest.mark.slow
def test_a_goal_the_robot_never_reaches_times_out_and_the_mission_goes_on(faulty_run):
    assert faulty_run["rc"] == 0, faulty_run["mapper"].report()
    assert faulty_run["robot_rc"] == 0, faulty_run["robot"].report()
    m = metrics(faulty_run["out"])
    assert m["failed_motions"] == 1 and m["viewpoints"] == VIEWPOINTS
    assert f"{VIEWPOINTS} frame(s) published, 0 message(s) refused, 1 goal(s) ignored" in (
        faulty_run["robot"].out.text()
    )
    assert "viewpoint skipped: no frame at goal 2 within 6.0 s" in faulty_run["mapper"].err.text()
