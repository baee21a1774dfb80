"""Atomic file writes: a run's outputs are either the old complete file or the new complete file.

Every writer here fills a temporary file in the destination folder, flushes and fsyncs it, then
``os.replace``-s it over the destination and fsyncs the folder. It never leaves a half-written file.

How it behaves:
    * The temporary file is ``.<name>.<random>.tmp`` next to the destination (same filesystem,
      so ``os.replace`` is atomic on POSIX and on Windows). If the writer raises, the temporary
      file is removed and the destination is left untouched. If the process is killed
      (SIGKILL, power loss) before the replace, the destination is still the old file and a
      stale ``.tmp`` file may remain; :func:`remove_stale_temp_files` cleans those up.
    * New files get the permissions a plain ``open(path, "w")`` would give (``0o666`` minus the
      umask); an existing destination keeps its permission bits.
    * JSON is strict (RFC 8259): NaN and infinities cannot be represented, so
      :func:`write_json` writes them as ``null``; numpy scalars and arrays become numbers and
      lists, paths become strings, dataclasses become objects.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import enum
import io
import json
import math
import os
import secrets
import stat
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from octosplat.core.errors import ValidationError

TEMP_SUFFIX = ".tmp"

__all__ = [
    "atomic_open",
    "remove_stale_temp_files",
    "to_jsonable",
    "write_bytes",
    "write_csv",
    "write_json",
    "write_npz",
    "write_text",
]


def _fsync_dir(folder: Path) -> None:
    """Make a rename inside ``folder`` durable (a no-op where folders cannot be opened)."""
    if os.name != "posix":
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _create_temp(path: Path) -> tuple[Path, int]:
    """Create ``.<name>.<random>.tmp`` next to ``path`` exclusively; returns it and its fd."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}{TEMP_SUFFIX}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
        except FileExistsError:
            continue
        return tmp, fd
    raise FileExistsError(f"could not create a temporary file next to {path}")


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike[str],
    mode: str = "wb",
    *,
    encoding: str | None = None,
    newline: str | None = None,
    fsync: bool = True,
) -> Iterator[IO[Any]]:
    """Open ``path`` for writing so that it appears complete or not at all.

    The file object writes to a temporary file in the same folder; on a clean exit from the
    ``with`` block it is flushed, fsynced and renamed over ``path``. On an exception the
    temporary file is deleted and ``path`` keeps its previous content.

    Args:
        path: destination file; its folder must exist.
        mode: ``"wb"`` or ``"w"`` (text).
        encoding: text encoding for ``"w"`` (default UTF-8).
        newline: passed to :func:`open` for text mode (``""`` for csv).
        fsync: fsync the file and the folder (durability across power loss); turn off only for
            scratch files.

    Yields:
        The open file object.

    Raises:
        ValidationError: on an unsupported ``mode``.
        FileNotFoundError: when the destination folder does not exist.
    """
    if mode not in ("wb", "w"):
        raise ValidationError("atomic_open.mode", mode, "'wb' or 'w'")
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"folder {folder} of {path.name} does not exist")
    tmp, fd = _create_temp(path)
    try:
        if path.exists():
            with contextlib.suppress(OSError):
                os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
        if mode == "wb":
            fh: IO[Any] = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding=encoding or "utf-8", newline=newline)
    except BaseException:
        os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    try:
        with fh:
            yield fh
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(folder)


def write_bytes(
    path: str | os.PathLike[str], data: bytes | bytearray | memoryview, *, fsync: bool = True
) -> Path:
    """Atomically write ``data`` to ``path``; returns the path."""
    with atomic_open(path, "wb", fsync=fsync) as fh:
        fh.write(data)
    return Path(path)


def write_text(
    path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8", fsync: bool = True
) -> Path:
    """Atomically write ``text`` to ``path`` (newlines written as given); returns the path."""
    with atomic_open(path, "w", encoding=encoding, newline="", fsync=fsync) as fh:
        fh.write(text)
    return Path(path)


def to_jsonable(obj: Any) -> Any:
    """A copy of ``obj`` made of JSON types only.

    numpy scalars become Python numbers, arrays nested lists, paths strings, enums their value,
    dataclasses dicts, tuples and sets lists; non-finite floats become ``None``.

    Raises:
        ValidationError: naming the offending key path for a value with no JSON form.
    """
    return _jsonable(obj, "$")


def _jsonable(obj: Any, where: str) -> Any:
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return _jsonable(obj.value, where)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj.tolist())]
        return _jsonable(obj.tolist(), where)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name), f"{where}.{f.name}") for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, int, float, bool)) and k is not None:
                raise ValidationError(f"{where}", f"key {k!r}", "string (or number) keys")
            out[str(k) if not isinstance(k, str) else k] = _jsonable(v, f"{where}.{k}")
        return out
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if hasattr(obj, "model_dump"):  # pydantic models
        return _jsonable(obj.model_dump(mode="json"), where)
    raise ValidationError(where, type(obj).__name__, "a JSON-serialisable value")


def write_json(
    path: str | os.PathLike[str],
    obj: Any,
    *,
    indent: int | None = 2,
    sort_keys: bool = False,
    fsync: bool = True,
) -> Path:
    """Atomically write ``obj`` as strict JSON (see :func:`to_jsonable`); returns the path."""
    text = json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)
    return write_text(path, text + "\n", fsync=fsync)


def write_csv(
    path: str | os.PathLike[str],
    rows: Sequence[Mapping[str, Any]] | Sequence[Sequence[Any]],
    fieldnames: Sequence[str] | None = None,
    *,
    fsync: bool = True,
) -> Path:
    """Atomically write a CSV file with a header row; returns the path.

    Args:
        path: destination.
        rows: dicts (keys are columns) or sequences (in ``fieldnames`` order).
        fieldnames: column order; required for sequence rows, default for dict rows is the
            keys of the first row. ``None`` values are written as empty cells, floats with
            full precision (``repr``).

    Raises:
        ValidationError: when sequence rows come without ``fieldnames``, a row has the wrong
            length, or a dict row has keys outside ``fieldnames``.
    """
    rows = list(rows)
    if fieldnames is None:
        if rows and not isinstance(rows[0], Mapping):
            raise ValidationError("write_csv.fieldnames", None, "column names for sequence rows")
        fieldnames = list(rows[0].keys()) if rows else []
    fieldnames = list(fieldnames)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(fieldnames)
    for i, row in enumerate(rows):
        if isinstance(row, Mapping):
            extra = set(row) - set(fieldnames)
            if extra:
                raise ValidationError(f"write_csv.rows[{i}]", sorted(extra), f"keys among {fieldnames}")
            values = [row.get(k) for k in fieldnames]
        else:
            values = list(row)
            if len(values) != len(fieldnames):
                raise ValidationError(f"write_csv.rows[{i}]", f"{len(values)} values", f"{len(fieldnames)}")
        writer.writerow([_csv_cell(v) for v in values])
    return write_text(path, buf.getvalue(), fsync=fsync)


def _csv_cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, (np.integer, np.bool_)):
        return v.item()
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return v


def write_npz(
    path: str | os.PathLike[str], *, compressed: bool = False, fsync: bool = True, **arrays: Any
) -> Path:
    """Atomically write arrays to an ``.npz`` file loadable with ``np.load(allow_pickle=False)``.

    Args:
        path: destination (kept as given; numpy's implicit ``.npz`` suffix is not added).
        compressed: deflate the members (smaller, slower).
        fsync: see :func:`atomic_open`.
        **arrays: name -> array-like; object arrays are refused (they would need pickle).

    Raises:
        ValidationError: for an object array.
    """
    prepared = {}
    for name, a in arrays.items():
        arr = np.asanyarray(a)
        if arr.dtype.hasobject:
            raise ValidationError(f"write_npz.{name}", f"dtype {arr.dtype}", "a non-object dtype")
        prepared[name] = arr
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with atomic_open(path, "wb", fsync=fsync) as fh:
        with zipfile.ZipFile(fh, "w", compression=method, allowZip64=True) as zf:
            for name, arr in prepared.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, arr, allow_pickle=False)
    return Path(path)


def remove_stale_temp_files(folder: str | os.PathLike[str], older_than_s: float = 0.0) -> int:
    """Delete temporary files a killed writer left in ``folder``; returns how many.

    Only names of the form ``.<name>.<hex>.tmp`` created by this module are touched.
    ``older_than_s`` spares files modified within that many seconds (a writer that is
    still running).
    """
    import time

    now = time.time()
    removed = 0
    for p in Path(folder).glob(f".*{TEMP_SUFFIX}"):
        parts = p.name[1 : -len(TEMP_SUFFIX)].rsplit(".", 1)
        if len(parts) != 2 or len(parts[1]) != 12 or not all(c in "0123456789abcdef" for c in parts[1]):
            continue
        try:
            if now - p.stat().st_mtime >= older_than_s:
                p.unlink()
                removed += 1
        except FileNotFoundError:
            continue
    return removed
