"""Checkpoints: save and load a nested state tree to one file, safely, with no pickle anywhere.

A checkpoint holds dicts, lists and tuples of numpy arrays, torch tensors and plain values (the
``state_dict()`` of a map, a backbone or an optimiser). :class:`CheckpointDir` keeps the latest one.

File format (``.ckpt``, version 1): a zip archive, like ``.npz``, holding

* ``manifest.json``: ``{"format": "octosplat-checkpoint", "version": 1, "meta": {...},
  "tree": <node>}``, where a node is one of ``{"t": "dict", "items": [[key, node], ...]}`` (keys
  are strings or ints, order kept), ``{"t": "list" | "tuple", "items": [node, ...]}``,
  ``{"t": "ndarray" | "npscalar", "ref": i, "dtype": ..., "shape": [...]}``,
  ``{"t": "tensor", "ref": i, "dtype": "torch.float32", "shape": [...], "requires_grad": bool,
  "device": "cuda:0"}``, ``{"t": "bytes", "ref": i}`` or a plain ``{"t": "none" | "bool" | "int" |
  "float" | "str", "v": ...}`` (non-finite floats as the strings ``"nan"``, ``"inf"``, ``"-inf"``);
* ``arrays/<i>.npy``: one standard ``.npy`` file per array, read back with
  ``allow_pickle=False``. Loading never executes code from the file.

Types and dtypes: every numpy dtype except object arrays; torch tensors of bool, uint8, int8,
int16, int32, int64, float16, float32, float64, complex64, complex128 and bfloat16 (stored as its
raw 16-bit pattern in a uint16 array, restored bit-exactly). Tensors come back on CPU by default
(``map_location``), with their dtype, shape and ``requires_grad``. Python ints of any size, floats,
bools, strings, bytes and None round-trip exactly. Anything else (objects, sets, sparse tensors,
non-string/int keys) is refused with a :class:`ValidationError` naming its path in the tree.
Writes are atomic (:mod:`octosplat.io.atomic`); the zip's CRC-32 catches corrupted members.
"""

from __future__ import annotations

import io
import json
import logging
import math
import re
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.io.atomic import atomic_open, remove_stale_temp_files, to_jsonable, write_json

log = logging.getLogger(__name__)

FORMAT = "octosplat-checkpoint"
VERSION = 1
SUFFIX = ".ckpt"

__all__ = ["CheckpointDir", "CheckpointError", "load_checkpoint", "read_checkpoint_meta", "save_checkpoint"]


class CheckpointError(ValidationError):
    """A checkpoint file is missing, corrupt or of an unknown format."""


_TORCH_NAMES = (
    "bool uint8 int8 int16 int32 int64 float16 float32 float64 complex64 complex128 bfloat16".split()
)


def _torch():
    import torch

    return torch


# ----------------------------------------------------------------------------- encode


class _Encoder:
    def __init__(self) -> None:
        self.arrays: list[np.ndarray] = []

    def add(self, arr: np.ndarray) -> int:
        self.arrays.append(arr if arr.flags.c_contiguous else arr.copy(order="C"))  # keeps 0-d arrays 0-d
        return len(self.arrays) - 1

    def node(self, obj: Any, where: str) -> dict:
        if obj is None:
            return {"t": "none"}
        if isinstance(obj, bool):
            return {"t": "bool", "v": obj}
        if isinstance(obj, int):
            return {"t": "int", "v": obj}
        if isinstance(obj, float):
            return {"t": "float", "v": obj if math.isfinite(obj) else repr(obj)}
        if isinstance(obj, str):
            return {"t": "str", "v": obj}
        if isinstance(obj, (bytes, bytearray)):
            return {"t": "bytes", "ref": self.add(np.frombuffer(bytes(obj), dtype=np.uint8))}
        if isinstance(obj, np.generic):
            arr = np.asarray(obj)
            self._check_dtype(arr, where)
            return {"t": "npscalar", "ref": self.add(arr), "dtype": arr.dtype.str, "shape": []}
        if isinstance(obj, np.ndarray):
            self._check_dtype(obj, where)
            return {"t": "ndarray", "ref": self.add(obj), "dtype": obj.dtype.str, "shape": list(obj.shape)}
        if isinstance(obj, dict):
            items = []
            for k, v in obj.items():
                if isinstance(k, bool) or not isinstance(k, (str, int)):
                    raise ValidationError(f"{where}", f"key {k!r}", "str or int keys")
                items.append([k, self.node(v, f"{where}.{k}")])
            return {"t": "dict", "items": items}
        if isinstance(obj, (list, tuple)):
            kind = "list" if isinstance(obj, list) else "tuple"
            return {"t": kind, "items": [self.node(v, f"{where}[{i}]") for i, v in enumerate(obj)]}
        if type(obj).__module__.startswith("torch") and hasattr(obj, "is_sparse"):
            return self._tensor(obj, where)
        raise ValidationError(
            where, type(obj).__name__, "arrays, tensors, dicts, lists, tuples or plain values"
        )

    @staticmethod
    def _check_dtype(arr: np.ndarray, where: str) -> None:
        if arr.dtype.hasobject:
            raise ValidationError(where, f"dtype {arr.dtype}", "a non-object dtype (no pickle)")

    def _tensor(self, t: Any, where: str) -> dict:
        torch = _torch()
        if not isinstance(t, torch.Tensor) or t.layout != torch.strided:
            raise ValidationError(
                where, f"{type(t).__name__} layout {getattr(t, 'layout', '?')}", "a dense tensor"
            )
        name = str(t.dtype).removeprefix("torch.")
        if name not in _TORCH_NAMES:
            raise ValidationError(where, f"dtype {t.dtype}", f"one of {', '.join(_TORCH_NAMES)}")
        c = t.detach().to("cpu").contiguous()
        arr = c.view(torch.int16).numpy().view(np.uint16) if t.dtype == torch.bfloat16 else c.numpy()
        return {
            "t": "tensor",
            "ref": self.add(arr),
            "dtype": str(t.dtype),
            "shape": list(t.shape),
            "requires_grad": bool(t.requires_grad),
            "device": str(t.device),
        }


def save_checkpoint(path: str | Path, state: Any, meta: dict | None = None, *, fsync: bool = True) -> Path:
    """Write ``state`` to ``path`` atomically in the format of the module docstring.

    Args:
        path: destination file (conventionally ``*.ckpt``).
        state: the tree to save.
        meta: small JSON-able facts stored in the manifest (step, config hash, ...).
        fsync: flush to stable storage before the file appears.

    Returns:
        The path written.

    Raises:
        ValidationError: naming the tree path of a value that cannot be stored.
    """
    enc = _Encoder()
    tree = enc.node(state, "state")
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "created": time.time(),
        "num_arrays": len(enc.arrays),
        "meta": to_jsonable(meta or {}),
        "tree": tree,
    }
    path = Path(path)
    with atomic_open(path, "wb", fsync=fsync) as fh:
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            zf.writestr("manifest.json", json.dumps(manifest))
            for i, arr in enumerate(enc.arrays):
                with zf.open(f"arrays/{i}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, arr, allow_pickle=False)
    return path


# ----------------------------------------------------------------------------- decode


def _read_manifest(zf: zipfile.ZipFile, path: Path) -> dict:
    try:
        manifest = json.loads(zf.read("manifest.json"))
    except KeyError:
        raise CheckpointError("checkpoint", str(path), "a zip with manifest.json") from None
    except (zipfile.BadZipFile, ValueError) as e:
        raise CheckpointError("checkpoint.manifest", f"{path}: {e}", "valid JSON") from None
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise CheckpointError(
            "checkpoint.format",
            f"{manifest.get('format')} v{manifest.get('version')}",
            f"{FORMAT} v{VERSION}",
        )
    return manifest


def read_checkpoint_meta(path: str | Path) -> dict:
    """The ``meta`` dict stored with a checkpoint (reads only the manifest).

    Raises:
        CheckpointError: when the file is missing, not a checkpoint, or corrupt.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            return dict(_read_manifest(zf, path)["meta"])
    except (OSError, zipfile.BadZipFile) as e:
        raise CheckpointError(
            "checkpoint", f"{type(e).__name__}: {e} in {path.name}", "a readable checkpoint"
        ) from None


class _Decoder:
    def __init__(self, zf: zipfile.ZipFile, map_location: str) -> None:
        self.zf = zf
        self.map_location = map_location

    def array(self, ref: int) -> np.ndarray:
        data = self.zf.read(f"arrays/{int(ref)}.npy")  # zipfile checks the CRC-32 here
        return np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)

    def node(self, n: dict, where: str) -> Any:
        t = n.get("t")
        if t == "none":
            return None
        if t in ("bool", "int", "str"):
            return n["v"]
        if t == "float":
            return float(n["v"])
        if t == "bytes":
            return self.array(n["ref"]).tobytes()
        if t == "ndarray":
            return self._checked(self.array(n["ref"]), n, where)
        if t == "npscalar":
            return self._checked(self.array(n["ref"]), n, where)[()]
        if t == "dict":
            return {k: self.node(v, f"{where}.{k}") for k, v in n["items"]}
        if t in ("list", "tuple"):
            items = [self.node(v, f"{where}[{i}]") for i, v in enumerate(n["items"])]
            return items if t == "list" else tuple(items)
        if t == "tensor":
            return self._tensor(n, where)
        raise CheckpointError(where, f"node type {t!r}", "a known node type")

    @staticmethod
    def _checked(arr: np.ndarray, n: dict, where: str) -> np.ndarray:
        if arr.dtype.str != n["dtype"] or list(arr.shape) != list(n["shape"]):
            raise CheckpointError(where, f"{arr.dtype.str} {list(arr.shape)}", f"{n['dtype']} {n['shape']}")
        return arr

    def _tensor(self, n: dict, where: str) -> Any:
        torch = _torch()
        arr = self.array(n["ref"])
        name = n["dtype"].removeprefix("torch.")
        if name not in _TORCH_NAMES:
            raise CheckpointError(where, n["dtype"], "a supported torch dtype")
        if name == "bfloat16":
            t = torch.from_numpy(arr.view(np.int16)).view(torch.bfloat16)
        else:
            t = torch.from_numpy(arr)
        if str(t.dtype) != n["dtype"] or list(t.shape) != list(n["shape"]):
            raise CheckpointError(where, f"{t.dtype} {list(t.shape)}", f"{n['dtype']} {n['shape']}")
        if self.map_location != "cpu":
            t = t.to(self.map_location)
        if n.get("requires_grad"):
            t.requires_grad_(True)
        return t


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> Any:
    """Read the state tree saved by :func:`save_checkpoint`.

    Args:
        path: the checkpoint file.
        map_location: torch device for tensors (``"cpu"`` by default; the saved device is kept
            in the manifest only).

    Raises:
        CheckpointError: when the file is missing, truncated, corrupt (CRC mismatch) or of
            another format.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            manifest = _read_manifest(zf, path)
            return _Decoder(zf, map_location).node(manifest["tree"], "state")
    except CheckpointError:
        raise
    except (OSError, zipfile.BadZipFile, KeyError, ValueError, EOFError) as e:
        raise CheckpointError(
            "checkpoint", f"{type(e).__name__}: {e} in {path.name}", "a complete checkpoint"
        ) from None


# ----------------------------------------------------------------------------- run folder


class CheckpointDir:
    """The checkpoints of one run: ``<folder>/ckpt-<step>.ckpt`` plus a ``latest.json`` pointer.

    :meth:`save` writes the new checkpoint completely (atomically), then points ``latest.json``
    at it, and only then deletes checkpoints beyond the ``keep`` newest. A crash at any moment
    therefore leaves at least one complete checkpoint. :meth:`latest` trusts ``latest.json``
    when it names a readable file and otherwise falls back to the newest readable checkpoint.

    Opening the folder (a run that starts or resumes) deletes the temporary files a killed writer
    left there (``.ckpt-<step>.ckpt.<hex>.tmp``, ``.latest.json.<hex>.tmp``): the folder belongs
    to one run, so no other writer can be filling them.

    Args:
        folder: the checkpoint folder (created if missing), e.g. ``<run>/checkpoints``.
        keep: how many complete checkpoints to keep (>= 1).

    Attributes:
        stale_removed: how many stale temporary files opening the folder deleted.
    """

    POINTER = "latest.json"
    _NAME = re.compile(r"^ckpt-(\d+)\.ckpt$")

    def __init__(self, folder: str | Path, keep: int = 1) -> None:
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValidationError("CheckpointDir.keep", keep, "an integer >= 1")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.keep = keep
        self.stale_removed = remove_stale_temp_files(self.folder)
        if self.stale_removed:
            log.info("removed %d stale temporary file(s) from %s", self.stale_removed, self.folder)

    def path_for(self, step: int) -> Path:
        """File name of the checkpoint at ``step``."""
        return self.folder / f"ckpt-{int(step):08d}{SUFFIX}"

    def steps(self) -> list[int]:
        """Steps of the checkpoint files present, ascending (complete or not)."""
        out = []
        for p in self.folder.iterdir():
            m = self._NAME.match(p.name)
            if m:
                out.append(int(m.group(1)))
        return sorted(out)

    def save(self, state: Any, step: int, meta: dict | None = None) -> Path:
        """Save ``state`` as the checkpoint of ``step`` (>= 0) and make it the latest."""
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise ValidationError("checkpoint.step", step, "an integer >= 0")
        step = int(step)
        path = save_checkpoint(self.path_for(step), state, {**(meta or {}), "step": step})
        write_json(self.folder / self.POINTER, {"file": path.name, "step": step, "time": time.time()})
        present = self.steps()
        kept = set(present[-self.keep :]) | {step}
        for old in present:
            if old not in kept:
                self.path_for(old).unlink(missing_ok=True)
        return path

    def latest(self) -> Path | None:
        """The newest complete checkpoint, or None when there is none."""
        candidates: list[Path] = []
        try:
            pointer = json.loads((self.folder / self.POINTER).read_text())
            candidates.append(self.folder / str(pointer["file"]))
        except (OSError, ValueError, KeyError, TypeError):
            pass
        candidates += [self.path_for(s) for s in reversed(self.steps())]
        for p in candidates:
            try:
                read_checkpoint_meta(p)
                return p
            except CheckpointError as e:
                log.warning("skipping unreadable checkpoint %s: %s", p.name, e)
        return None

    def load_latest(self, map_location: str = "cpu") -> tuple[Any, int] | None:
        """``(state, step)`` of the newest complete checkpoint, or None."""
        p = self.latest()
        if p is None:
            return None
        return load_checkpoint(p, map_location), int(read_checkpoint_meta(p)["step"])
