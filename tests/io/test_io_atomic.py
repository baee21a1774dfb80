"""Atomic writes: complete new file or untouched old file, never a torn one."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from octosplat.core.errors import ValidationError
from octosplat.io.atomic import (
    atomic_open,
    remove_stale_temp_files,
    to_jsonable,
    write_bytes,
    write_csv,
    write_json,
    write_npz,
    write_text,
)


def _temp_files(folder: Path) -> list[Path]:
    return sorted(folder.glob(".*.tmp"))


def test_write_text_and_bytes_replace_content(tmp_path: Path) -> None:
    p = tmp_path / "a.txt"
    write_text(p, "first\n")
    write_text(p, "second\r\nline")
    assert p.read_bytes() == b"second\r\nline"  # newlines are kept as given
    write_bytes(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    assert _temp_files(tmp_path) == []


def test_exception_mid_write_keeps_old_file_and_cleans_temp(tmp_path: Path) -> None:
    p = tmp_path / "metrics.json"
    write_text(p, "old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_open(p, "w") as fh:
            fh.write("new but incomplete")
            fh.flush()
            raise RuntimeError("boom")
    assert p.read_text() == "old"
    assert _temp_files(tmp_path) == []


@pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")
def test_process_killed_between_write_and_replace_keeps_old_file(tmp_path: Path) -> None:
    p = tmp_path / "fruits.csv"
    write_text(p, "id,volume\n0,1.0\n")
    script = textwrap.dedent(
        f"""
        import os, signal
        from octosplat.io.atomic import atomic_open
        with atomic_open({str(p)!r}, "w") as fh:
            fh.write("id,volume\\n" + "9,9.9\\n" * 10000)
            fh.flush()
            os.fsync(fh.fileno())
            os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert p.read_text() == "id,volume\n0,1.0\n"
    stale = _temp_files(tmp_path)
    assert len(stale) == 1 and stale[0].stat().st_size > 10000  # the torn write went to the temp file
    assert remove_stale_temp_files(tmp_path, older_than_s=3600.0) == 0  # too recent: spared
    assert remove_stale_temp_files(tmp_path) == 1
    assert _temp_files(tmp_path) == [] and p.exists()


def test_new_file_permissions_follow_umask_and_existing_mode_is_kept(tmp_path: Path) -> None:
    if os.name != "posix":
        pytest.skip("POSIX permission bits")
    old = os.umask(0o022)
    try:
        p = write_text(tmp_path / "n.txt", "x")
        assert (p.stat().st_mode & 0o777) == 0o644
        os.chmod(p, 0o600)
        write_text(p, "y")
        assert (p.stat().st_mode & 0o777) == 0o600
    finally:
        os.umask(old)


def test_missing_folder_and_bad_mode_raise(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_text(tmp_path / "nope" / "a.txt", "x")
    with pytest.raises(ValidationError, match="atomic_open.mode"):
        with atomic_open(tmp_path / "a", "a"):
            pass


@dataclass
class _Stats:
    psnr: float
    count: np.int64


def test_json_is_strict_and_converts_numpy(tmp_path: Path) -> None:
    obj = {
        "a": np.float32(1.5),
        "nan": float("nan"),
        "inf": np.float64(np.inf),
        "arr": np.arange(3, dtype=np.int16),
        "path": tmp_path,
        "dc": _Stats(psnr=20.0, count=np.int64(3)),
        "t": (1, 2),
        "b": np.bool_(True),
    }
    p = write_json(tmp_path / "m.json", obj)
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text)
    assert back == {
        "a": 1.5,
        "nan": None,
        "inf": None,
        "arr": [0, 1, 2],
        "path": str(tmp_path),
        "dc": {"psnr": 20.0, "count": 3},
        "t": [1, 2],
        "b": True,
    }
    with pytest.raises(ValidationError, match=r"\$\.bad"):
        to_jsonable({"bad": object()})


def test_csv_round_trip_with_full_float_precision(tmp_path: Path) -> None:
    rows = [
        {"id": 0, "x": 0.1 + 0.2, "volume": np.float32(2.5e-5), "note": None},
        {"id": np.int64(1), "x": -1.0, "volume": 1e-7, "note": "merged"},
    ]
    p = write_csv(tmp_path / "fruits.csv", rows)
    with p.open(newline="") as fh:
        back = list(csv.DictReader(fh))
    assert [r["id"] for r in back] == ["0", "1"]
    assert float(back[0]["x"]) == 0.1 + 0.2
    assert float(back[0]["volume"]) == float(np.float32(2.5e-5))
    assert back[0]["note"] == "" and back[1]["note"] == "merged"
    p2 = write_csv(tmp_path / "seq.csv", [(1, 2.0)], fieldnames=["a", "b"])
    assert p2.read_text() == "a,b\n1,2.0\n"
    with pytest.raises(ValidationError):
        write_csv(tmp_path / "bad.csv", [(1, 2.0)])
    with pytest.raises(ValidationError):
        write_csv(tmp_path / "bad.csv", [{"a": 1, "zzz": 2}], fieldnames=["a"])
    assert not (tmp_path / "bad.csv").exists()


def test_npz_loads_without_pickle(tmp_path: Path) -> None:
    a = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    b = np.array([True, False])
    for compressed in (False, True):
        p = write_npz(tmp_path / f"x{compressed}.npz", compressed=compressed, points=a, mask=b)
        with np.load(p, allow_pickle=False) as z:
            assert z["points"].dtype == np.float32 and np.array_equal(z["points"], a)
            assert np.array_equal(z["mask"], b)
    with pytest.raises(ValidationError, match="write_npz.o"):
        write_npz(tmp_path / "o.npz", o=np.array([object()]))
    assert not (tmp_path / "o.npz").exists()
    assert math.isfinite(float(a.sum()))
