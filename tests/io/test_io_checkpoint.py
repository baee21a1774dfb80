"""Checkpoints: exact round trip of nested state, no pickle, corruption detected, latest kept."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from octosplat.core.errors import ValidationError
from octosplat.io import checkpoint as ckpt_mod
from octosplat.io.checkpoint import (
    CheckpointDir,
    CheckpointError,
    load_checkpoint,
    read_checkpoint_meta,
    save_checkpoint,
)


def _state() -> dict:
    rng = np.random.default_rng(0)
    return {
        "map": {
            "keys": rng.integers(-(2**40), 2**40, size=(50, 3), dtype=np.int64),
            "log_odds": rng.normal(size=(50, 4)).astype(np.float32),
            "mask": rng.uniform(size=17) > 0.5,
            "half": rng.normal(size=(3, 2)).astype(np.float16),
            "cplx": (rng.normal(size=4) + 1j * rng.normal(size=4)).astype(np.complex64),
            "transposed": np.arange(12, dtype=np.float64).reshape(3, 4).T,  # non-contiguous
            "empty": np.zeros((0, 3), dtype=np.float32),
            "scalar0d": np.array(3.5),
            "resolution": 0.05,
        },
        "backbone": {
            "means": torch.randn(10, 3, requires_grad=True),
            "bf16": torch.randn(5, 2).to(torch.bfloat16),
            "ids": torch.arange(7, dtype=torch.int64),
            "flags": torch.tensor([True, False]),
            "u8": torch.tensor([0, 255], dtype=torch.uint8),
        },
        "history": [1, 2.5, "three", None, True, (4, 5), b"\x00\xffraw"],
        7: {"int-keyed": np.int32(-3), "f": np.float32(0.25)},
        "big": 2**70,
        "nan": float("nan"),
        "inf": float("-inf"),
        "empty_list": [],
        "empty_dict": {},
    }


def _assert_same(a, b, where: str = "state") -> None:
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, dict):
        assert list(a.keys()) == list(b.keys()), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), where
    elif isinstance(a, np.generic):
        assert a.dtype == b.dtype and a == b, where
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and a.requires_grad == b.requires_grad, where
        assert torch.equal(a.detach(), b.detach()), where
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b), where
    else:
        assert a == b, where


def test_round_trip_is_exact(tmp_path: Path) -> None:
    state = _state()
    p = save_checkpoint(tmp_path / "s.ckpt", state, meta={"step": 3, "config": {"res": 0.05}})
    back = load_checkpoint(p)
    _assert_same(state, back)
    assert back["backbone"]["means"].device.type == "cpu"
    assert read_checkpoint_meta(p) == {"step": 3, "config": {"res": 0.05}}


def test_file_is_a_zip_of_npy_files_and_json_without_pickle(tmp_path: Path) -> None:
    p = save_checkpoint(tmp_path / "s.ckpt", _state())
    with zipfile.ZipFile(p) as zf:
        names = zf.namelist()
        manifest = json.loads(zf.read("manifest.json"))
        assert manifest["format"] == "octosplat-checkpoint" and manifest["version"] == 1
        assert all(n == "manifest.json" or (n.startswith("arrays/") and n.endswith(".npy")) for n in names)
        assert len(names) - 1 == manifest["num_arrays"]
        for n in names[1:]:
            with zf.open(n) as fh:
                np.lib.format.read_array(fh, allow_pickle=False)  # every member loads without pickle


def test_real_optimizer_state_round_trips(tmp_path: Path) -> None:
    w = torch.nn.Parameter(torch.randn(4, 3))
    opt = torch.optim.Adam([w], lr=1e-3)
    for _ in range(3):
        opt.zero_grad()
        (w**2).sum().backward()
        opt.step()
    p = save_checkpoint(tmp_path / "opt.ckpt", {"opt": opt.state_dict(), "w": w.detach()})
    back = load_checkpoint(p)
    w2 = torch.nn.Parameter(back["w"].clone())
    opt2 = torch.optim.Adam([w2], lr=1.0)
    opt2.load_state_dict(back["opt"])
    assert opt2.param_groups[0]["lr"] == 1e-3
    assert torch.equal(opt2.state[w2]["exp_avg"], opt.state[w]["exp_avg"])


@pytest.mark.parametrize(
    "bad, where",
    [
        ({"a": {"b": object()}}, "state.a.b"),
        ({"s": {1, 2}}, "state.s"),
        ({"o": np.array([None, 1], dtype=object)}, "state.o"),
        ({(1, 2): 3}, "state"),
        ({"sp": torch.eye(3).to_sparse()}, "state.sp"),
    ],
)
def test_unsupported_values_are_refused_with_their_path(tmp_path: Path, bad: dict, where: str) -> None:
    with pytest.raises(ValidationError, match=rf"^{where}"):
        save_checkpoint(tmp_path / "bad.ckpt", bad)
    assert not (tmp_path / "bad.ckpt").exists()


def test_corrupt_truncated_and_foreign_files_raise_checkpoint_error(tmp_path: Path) -> None:
    arr = np.arange(1000, dtype=np.float64)
    p = save_checkpoint(tmp_path / "s.ckpt", {"a": arr})
    data = bytearray(p.read_bytes())
    i = data.find(arr[500:501].tobytes())
    data[i] ^= 0xFF  # flip bits inside the array payload
    bad = tmp_path / "flipped.ckpt"
    bad.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="BadZipFile|CRC"):
        load_checkpoint(bad)
    trunc = tmp_path / "trunc.ckpt"
    trunc.write_bytes(p.read_bytes()[: len(data) // 2])
    with pytest.raises(CheckpointError):
        load_checkpoint(trunc)
    foreign = tmp_path / "foreign.ckpt"
    with zipfile.ZipFile(foreign, "w") as zf:
        zf.writestr("manifest.json", json.dumps({"format": "other", "version": 9}))
    with pytest.raises(CheckpointError, match="checkpoint.format"):
        load_checkpoint(foreign)
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "missing.ckpt")


def test_checkpoint_dir_keeps_latest_and_removes_older(tmp_path: Path) -> None:
    cd = CheckpointDir(tmp_path / "ckpts", keep=1)
    assert cd.latest() is None and cd.load_latest() is None
    for step in (1, 2, 3):
        cd.save({"step_value": np.array([step])}, step)
    assert cd.steps() == [3]
    state, step = cd.load_latest()
    assert step == 3 and state["step_value"].tolist() == [3]
    cd2 = CheckpointDir(tmp_path / "two", keep=2)
    for step in (10, 20, 30):
        cd2.save({"v": step}, step)
    assert cd2.steps() == [20, 30]
    with pytest.raises(ValidationError, match="keep"):
        CheckpointDir(tmp_path / "x", keep=0)
    with pytest.raises(ValidationError, match="checkpoint.step"):
        cd.save({}, -1)


def test_crash_before_pointer_update_keeps_previous_checkpoint(tmp_path: Path, monkeypatch) -> None:
    cd = CheckpointDir(tmp_path, keep=1)
    cd.save({"v": 1}, 1)

    def die(*args, **kwargs):
        raise KeyboardInterrupt("killed while writing latest.json")

    monkeypatch.setattr(ckpt_mod, "write_json", die)
    with pytest.raises(KeyboardInterrupt):
        cd.save({"v": 2}, 2)
    assert cd.steps() == [1, 2]  # the old one is only deleted after the pointer moved
    state, step = cd.load_latest()
    assert (state, step) == ({"v": 1}, 1)


def test_latest_falls_back_when_pointer_or_newest_file_is_bad(tmp_path: Path) -> None:
    cd = CheckpointDir(tmp_path, keep=3)
    cd.save({"v": 1}, 1)
    cd.save({"v": 2}, 2)
    (tmp_path / "latest.json").write_text("{not json")
    assert cd.load_latest() == ({"v": 2}, 2)
    cd.path_for(5).write_bytes(b"PK\x03\x04 garbage")  # a newer but unreadable file
    (tmp_path / "latest.json").unlink()
    assert cd.load_latest() == ({"v": 2}, 2)
