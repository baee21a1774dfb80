"""Processes of a mission over real Zenoh on loopback, for the wire tests: ``octosplat sim-robot``
and ``octosplat run`` started as the user starts them, their output read line by line."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
WIRE = ROOT / "configs" / "smoke_wire.yaml"
SMALL = ["camera.width=80", "camera.height=60", "mission.viewpoints_per_waypoint=3"]
"""Overrides both sides share: a smaller camera and three viewpoints (the robot and the mapper
must agree on the camera)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_is_free(port: int) -> bool:
    """Nothing listens on ``port`` any more (connections left in TIME_WAIT do not count)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
    return True


class Lines:
    """Collects a stream's lines on a thread; :meth:`wait_for` blocks until one matches."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def text(self) -> str:
        self._thread.join(5)
        with self._cond:
            return "\n".join(self.lines)


class Proc:
    """A started ``octosplat`` command with its stdout and stderr collected."""

    def __init__(self, args: list[str]) -> None:
        self.args = args
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "octosplat", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.out = Lines(self.popen.stdout)
        self.err = Lines(self.popen.stderr)

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()

    def report(self) -> str:
        """Both streams' tails, for assertion messages."""
        return f"$ octosplat {' '.join(self.args)}\n{self.out.text()[-2000:]}\n{self.err.text()[-4000:]}"


def start_robot(
    port: int, *extra: str, overrides: list[str] = SMALL, connect: bool = False, ready_s: float = 180
) -> Proc:
    """``octosplat -v sim-robot`` on smoke.yaml, once it says it is ready: a router listening on
    ``port``, or with ``connect`` a peer connecting to a router there."""
    sets = [a for o in overrides for a in ("--set", o)]
    where = (
        ["--connect", f"tcp/127.0.0.1:{port}", "--mode", "client"]
        if connect
        else ["--listen", f"tcp/127.0.0.1:{port}"]
    )
    robot = Proc(["-v", "sim-robot", str(SMOKE), *sets, *where, *extra])
    if not robot.out.wait_for("sim-robot ready", ready_s):
        robot.kill()
        raise AssertionError(f"the robot did not start:\n{robot.report()}")
    return robot


def start_mapper(out: Path, port: int, *overrides: str, config: Path = WIRE) -> Proc:
    """``octosplat run`` of ``config`` into ``out``, connected to a robot on ``port``."""
    sets = [
        a
        for o in (
            *SMALL,
            "output.report=false",  # no figures: the tests read metrics.json
            f"transport.connect={json.dumps([f'tcp/127.0.0.1:{port}'])}",
            *overrides,
        )
        for a in ("--set", o)
    ]
    return Proc(["run", str(config), "--out", str(out), "--no-progress", *sets])


def metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())
