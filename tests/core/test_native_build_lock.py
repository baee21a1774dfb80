"""The kernel build lock: a build killed midway never blocks later processes."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

from octosplat.core.native import _build_lock


def test_a_stale_torch_lock_file_is_removed_by_the_lock_holder(tmp_path):
    (tmp_path / "lock").write_text("")  # what a killed torch build leaves behind
    with _build_lock(tmp_path):
        assert not (tmp_path / "lock").exists()


def test_the_lock_is_released_when_its_holder_is_killed(tmp_path):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                f"""
                import time
                from pathlib import Path
                from octosplat.core.native import _build_lock
                with _build_lock(Path({str(tmp_path)!r})):
                    Path({str(tmp_path / 'held')!r}).write_text('')
                    time.sleep(60)
                """
            ),
        ]
    )
    try:
        deadline = time.time() + 30
        while not (tmp_path / "held").exists() and time.time() < deadline:
            time.sleep(0.05)
        assert (tmp_path / "held").exists()
        holder.kill()
        holder.wait()
        t0 = time.perf_counter()
        with _build_lock(tmp_path):
            pass
        assert time.perf_counter() - t0 < 5.0
    finally:
        holder.kill()
