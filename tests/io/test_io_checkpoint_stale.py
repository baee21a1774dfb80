"""A resumed run starts from a clean checkpoint folder: a killed writer's temporary files go."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from octosplat.io.checkpoint import CheckpointDir

KILLED_WRITER = """
import os, signal, sys
from octosplat.io.atomic import atomic_open
from octosplat.io.checkpoint import CheckpointDir

folder = sys.argv[1]
cd = CheckpointDir(folder)
cd.save({"v": 1}, 1)
with atomic_open(cd.path_for(2), "wb") as fh:  # the next checkpoint, half written
    fh.write(b"PK" + b"x" * 4096)
    fh.flush()
    os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_resuming_removes_the_temporary_files_of_a_killed_writer(tmp_path: Path) -> None:
    folder = tmp_path / "checkpoints"
    cmd = [sys.executable, "-c", KILLED_WRITER, str(folder)]
    proc = subprocess.run(cmd, capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    stale = sorted(p.name for p in folder.glob(".ckpt-*.tmp"))
    assert len(stale) == 1 and stale[0].startswith(".ckpt-00000002.ckpt.")
    (folder / ".latest.json.0123456789ab.tmp").write_text("{")  # a pointer write cut short
    (folder / "notes.tmp").write_text("not ours")  # names this module never creates stay
    (folder / ".draft.tmp").write_text("not ours")

    resumed = CheckpointDir(folder)

    assert resumed.stale_removed == 2
    assert list(folder.glob(".ckpt-*.tmp")) == [] and not (folder / ".latest.json.0123456789ab.tmp").exists()
    assert (folder / "notes.tmp").exists() and (folder / ".draft.tmp").exists()
    assert resumed.load_latest() == ({"v": 1}, 1)  # the last complete checkpoint is intact
    resumed.save({"v": np.arange(3)}, 2)
    state, step = resumed.load_latest()
    assert step == 2 and state["v"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp")) == [".draft.tmp", "notes.tmp"]


def test_a_fresh_folder_has_nothing_to_remove(tmp_path: Path) -> None:
    cd = CheckpointDir(tmp_path / "new")
    assert cd.stale_removed == 0 and os.listdir(cd.folder) == []
