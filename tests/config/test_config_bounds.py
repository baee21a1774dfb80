"""Config loading is bounded: every hostile file is one clear ConfigError, fast, never a traceback."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from octosplat.config import budget, load_config
from octosplat.config.budget import GAUSSIAN_BYTES, available_memory, check_memory_budget, estimate_memory
from octosplat.config.loader import MAX_ALIASES, MAX_CONFIG_BYTES, MAX_FILES, load_layers
from octosplat.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def _write(tmp_path: Path, text: str | bytes, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def _one_line_error(path: Path | None, overrides: list[str] | None = None) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(path, overrides)
    assert len(e.value.messages) == 1, e.value.messages
    assert "\n" not in e.value.messages[0] and "Traceback" not in e.value.messages[0]
    return e.value.messages[0]


# ----------------------------------------------------------------------------- files


def test_a_non_utf8_file_is_one_line_naming_the_file(tmp_path: Path) -> None:
    p = _write(tmp_path, "camera:\n  width: 640\n  note: caf\xe9\n".encode("latin-1"))
    msg = _one_line_error(p)
    assert str(p) in msg and "UTF-8" in msg and "0xe9" in msg


def test_a_binary_file_is_one_line_naming_the_file(tmp_path: Path) -> None:
    p = _write(tmp_path, bytes(range(256)) * 4)
    msg = _one_line_error(p)
    assert str(p) in msg and "binary" in msg


def test_control_characters_are_one_line(tmp_path: Path) -> None:
    p = _write(tmp_path, "camera:\n  width: 6\x0140\n")
    msg = _one_line_error(p)
    assert str(p) in msg


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_extends_dev_zero_is_refused_without_reading(tmp_path: Path) -> None:
    p = _write(tmp_path, "extends: /dev/zero\ncamera: {width: 64}\n")
    t0 = time.perf_counter()
    msg = _one_line_error(p)
    assert time.perf_counter() - t0 < 1.0
    assert "/dev/zero" in msg and "not a regular file" in msg


def test_a_fifo_or_folder_is_refused_without_blocking(tmp_path: Path) -> None:
    (tmp_path / "dir.yaml").mkdir()
    assert "not a regular file" in _one_line_error(tmp_path / "dir.yaml")
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.yaml")
        p = _write(tmp_path, "extends: pipe.yaml\n")
        assert "not a regular file" in _one_line_error(p)


def test_a_file_over_the_size_limit_is_refused(tmp_path: Path) -> None:
    big = _write(tmp_path, "camera:\n  width: 64\n" + "#" * MAX_CONFIG_BYTES + "\n", "big.yaml")
    p = _write(tmp_path, "extends: big.yaml\n")
    msg = _one_line_error(p)
    assert str(big) in msg and str(MAX_CONFIG_BYTES) in msg


def test_an_anchor_bomb_fails_in_well_under_a_second(tmp_path: Path) -> None:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    p = _write(tmp_path, "\n".join(lines) + "\n")  # 9**9 values once expanded
    t0 = time.perf_counter()
    msg = _one_line_error(p)
    assert time.perf_counter() - t0 < 0.5
    assert str(p) in msg and "aliases" in msg


def test_too_many_aliases_and_a_self_referencing_alias_are_refused(tmp_path: Path) -> None:
    many = "x: &x 1\nl: [" + ", ".join(["*x"] * (MAX_ALIASES + 1)) + "]\n"
    assert "aliases" in _one_line_error(_write(tmp_path, many, "many.yaml"))
    assert "aliases" in _one_line_error(_write(tmp_path, "a: &a [*a]\n", "self.yaml"))


def test_an_anchor_bomb_in_an_override_fails_fast() -> None:
    value = "[" + ",".join(["&a [1,1,1,1,1,1,1,1,1]"] + [f"&{c} [" + ",".join([f"*{p}"] * 9) + "]"
                                                        for p, c in zip("abcdefgh", "bcdefghi")]) + "]"
    t0 = time.perf_counter()
    msg = _one_line_error(None, [f"scene.note={value}"])
    assert time.perf_counter() - t0 < 0.5 and "aliases" in msg and msg.startswith("--set scene.note=")


def test_a_few_aliases_still_work(tmp_path: Path) -> None:
    p = _write(tmp_path, "camera: &cam {width: 160, height: 120}\neval: {novel_views: 2}\n")
    assert load_config(p).camera.width == 160


def test_deep_nesting_is_refused(tmp_path: Path) -> None:
    p = _write(tmp_path, "camera: " + "[" * 5000 + "]" * 5000 + "\n")
    assert "nested deeper" in _one_line_error(p)


def test_an_extends_fan_out_is_bounded(tmp_path: Path) -> None:
    _write(tmp_path, "camera: {width: 64}\n", "leaf.yaml")
    _write(tmp_path, "extends: [" + ", ".join(["leaf.yaml"] * 9) + "]\n", "mid.yaml")
    p = _write(tmp_path, "extends: [" + ", ".join(["mid.yaml"] * 9) + "]\n")
    assert f"more than {MAX_FILES} files" in _one_line_error(p)


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n", "{}\n", "~\n"])
def test_an_empty_file_is_not_a_pipeline(tmp_path: Path, text: str) -> None:
    p = _write(tmp_path, text)
    msg = _one_line_error(p)
    assert str(p) in msg and "empty" in msg


def test_a_file_holding_no_mapping_is_an_error(tmp_path: Path) -> None:
    assert "must be a mapping" in _one_line_error(_write(tmp_path, "- camera\n- mission\n"))


def test_shipped_configs_still_load_fast() -> None:
    t0 = time.perf_counter()
    layered = load_layers(ROOT / "configs" / "smoke.yaml")
    assert time.perf_counter() - t0 < 1.0 and layered.data["camera"]["width"] == 160


# ----------------------------------------------------------------------------- schema bounds


@pytest.mark.parametrize(
    "override, field",
    [
        ("occupancy.resolution=1e-6", "occupancy.resolution"),
        ("occupancy.resolution=0.0005", "occupancy.resolution"),
        ("camera.width=100000", "camera.width"),
        ("camera.height=9000", "camera.height"),
        ("camera.max_depth=1000", "camera.max_depth"),
        ("camera.fx=1e300", "camera"),
        ("mission.viewpoints_per_waypoint=1000000", "mission.viewpoints_per_waypoint"),
        ("eval.novel_views=1000000", "eval.novel_views"),
    ],
)
def test_absurd_values_are_schema_errors_naming_the_field(override: str, field: str) -> None:
    msg = _one_line_error(None, [override])
    assert f"{field}:" in msg and f"--set {override}" in msg


def test_resolution_in_a_file_points_at_its_line(tmp_path: Path) -> None:
    p = _write(tmp_path, "occupancy:\n  resolution: 1.0e-6\n")
    msg = _one_line_error(p)
    assert msg.startswith(f"{p}:2:") and "occupancy.resolution" in msg


def test_octomap_resolution_is_bounded_too() -> None:
    msg = _one_line_error(None, ["occupancy.type=octomap", "occupancy.resolution=1e-6"])
    assert "occupancy.resolution" in msg


# ----------------------------------------------------------------------------- memory budget


def test_the_default_pipeline_fits_in_a_few_gib() -> None:
    est = estimate_memory(load_config(None))
    assert 0.1 * 2**30 < est.total < 4 * 2**30
    assert {p.name for p in est.parts} == {"frames", "keyframes", "Gaussians", "voxels"}


def test_the_estimate_follows_the_settings() -> None:
    base = estimate_memory(load_config(None))
    fine = estimate_memory(load_config(None, ["occupancy.resolution=0.01"]))
    voxels = {p.name: p.nbytes for p in base.parts}["voxels"]
    assert {p.name: p.nbytes for p in fine.parts}["voxels"] == pytest.approx(voxels * 125, rel=1e-6)
    no_backbone = estimate_memory(load_config(None, ["backbone=null"]))
    assert "Gaussians" not in {p.name for p in no_backbone.parts}
    wide = estimate_memory(load_config(None, ["camera.width=1280", "camera.height=960"]))
    gaussians = {p.name: p.nbytes for p in base.parts}["Gaussians"] / GAUSSIAN_BYTES
    wide_gaussians = {p.name: p.nbytes for p in wide.parts}["Gaussians"] / GAUSSIAN_BYTES
    assert wide_gaussians == pytest.approx(4 * gaussians)


def test_a_millimetre_map_names_the_resolution_when_memory_is_short(monkeypatch) -> None:
    monkeypatch.setattr(budget, "available_memory", lambda: 2**60)
    config = load_config(None, ["occupancy.resolution=0.001"])  # fits a (hypothetical) 1 EiB machine
    with pytest.raises(ConfigError) as e:
        check_memory_budget(config, available=16 * 2**30)
    (msg,) = e.value.messages
    assert msg.startswith("occupancy.resolution:") and "voxels" in msg and "16.0 GiB is available" in msg


def test_load_config_checks_the_budget_and_points_at_the_source(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setattr(budget, "available_memory", lambda: 64 * 2**20)  # a 64 MiB machine
    p = _write(tmp_path, "occupancy:\n  resolution: 0.002\n")
    msg = _one_line_error(p)
    assert msg.startswith(f"{p}:2:") and " occupancy.resolution: " in msg and "0.1 GiB is available" in msg
    monkeypatch.setattr(budget, "available_memory", lambda: None)  # unknown: not checked
    assert load_config(p).occupancy.resolution == 0.002


def test_an_absurd_run_is_a_config_error_at_validation(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        "camera: {width: 8192, height: 8192}\n"
        "backbone: {downscale: 1}\n"
        "mission: {viewpoints_per_waypoint: 10000, waypoints: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}\n",
    )
    msg = _one_line_error(p)  # hundreds of TiB of Gaussians: beyond any machine
    assert msg.startswith(f"{p}:") and "camera.width" in msg and "Gaussians" in msg


def test_available_memory_is_read() -> None:
    avail = available_memory()
    if os.path.exists("/proc/meminfo"):
        assert avail is not None and avail > 0
