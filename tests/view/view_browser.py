"""Headless Chromium (Debian's package) for the viewer tests: start it on a page, stop it and
every process it started, and check that a TCP port is free again."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_is_free(port: int) -> bool:
    """Whether ``port`` on 127.0.0.1 can be bound (nothing serves on it)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def group_alive(pgid: int) -> list[int]:
    """Pids of live (non-zombie) processes in process group ``pgid``."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive


def dump_dom(url: str, budget_ms: int = 15000, timeout: float = 90.0) -> str:
    """The page's DOM after ``budget_ms`` of virtual time (``chromium --dump-dom``)."""
    with tempfile.TemporaryDirectory(prefix="octosplat-chromium-") as profile:
        out = subprocess.run(
            [
                str(CHROMIUM),
                *FLAGS,
                f"--user-data-dir={profile}",
                f"--virtual-time-budget={budget_ms}",
                "--dump-dom",
                url,
            ],
            capture_output=True,
            text=True,
            timeout=timeout,
            start_new_session=True,
        )
    return out.stdout


class Browser:
    """Headless Chromium showing ``url`` until :meth:`close` (in its own process group)."""

    def __init__(self, url: str) -> None:
        self._profile = tempfile.TemporaryDirectory(prefix="octosplat-chromium-")
        self.proc = subprocess.Popen(
            [
                str(CHROMIUM),
                *FLAGS,
                f"--user-data-dir={self._profile.name}",
                "--remote-debugging-port=0",
                "--window-size=800,600",
                url,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.pgid = self.proc.pid

    def close(self, timeout: float = 20.0) -> list[int]:
        """Stop the browser and all its processes; returns the pids still alive (none)."""
        if self.proc.poll() is None:
            os.killpg(self.pgid, signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.pgid, signal.SIGKILL)
            self.proc.wait(timeout)
        end = time.monotonic() + timeout
        while group_alive(self.pgid) and time.monotonic() < end:
            time.sleep(0.2)
        left = group_alive(self.pgid)
        if left:
            os.killpg(self.pgid, signal.SIGKILL)
        self._profile.cleanup()
        return left
