"""Pipeline configs: shipped configs validate, user errors name file, line, column and field."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from octosplat.config import dump_config, load_config
from octosplat.config.loader import load_layers, parse_override
from octosplat.config.schema import pipeline_schema
from octosplat.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "configs").glob("*.yaml"))


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _errors(path, overrides=()) -> list[str]:
    with pytest.raises(ConfigError) as e:
        load_config(path, list(overrides))
    return e.value.messages


def test_there_are_shipped_configs():
    names = {p.name for p in SHIPPED}
    assert {"base.yaml", "sim.yaml", "lab.yaml", "greenhouse.yaml", "smoke.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_config_validates(path):
    cfg = load_config(path)
    data = dump_config(cfg)
    assert data["camera"]["width"] > 0
    # the resolved config is itself a valid config (what a run saves can be run again)
    again = load_config(_write_resolved(path, data))
    assert dump_config(again) == data


def _write_resolved(path: Path, data: dict) -> Path:
    out = Path(__import__("tempfile").mkdtemp()) / f"resolved_{path.name}"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def test_defaults_are_the_papers_table_ii():
    d = dump_config(load_config(ROOT / "configs" / "sim.yaml"))
    assert d["occupancy"]["resolution"] == 0.05 and d["occupancy"]["max_range"] == 1.0
    assert d["backbone"]["iterations"] == 60
    assert [m["type"] for m in d["backbone"]["mixins"]] == ["robust_mapping", "background_pruning"]
    assert d["mission"]["viewpoints_per_waypoint"] == 12
    assert d["planner"]["n_near"] == 4 and d["planner"]["k_exec"] == 4


def test_overrides_apply_and_parse_yaml_values(tmp_path):
    cfg = load_config(
        ROOT / "configs" / "sim.yaml",
        ["backbone.iterations=30", "camera.width=320", "backbone.mixins=[robust_mapping]"],
    )
    d = dump_config(cfg)
    assert d["backbone"]["iterations"] == 30 and isinstance(d["backbone"]["iterations"], int)
    assert d["camera"]["width"] == 320
    assert [m["type"] for m in d["backbone"]["mixins"]] == ["robust_mapping"]
    assert parse_override("a.b=[1, 2]") == (["a", "b"], [1, 2])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_override("backbone.iterations")


def test_typo_in_a_field_names_file_line_and_suggests(tmp_path):
    p = _write(tmp_path, "c.yaml", "backbone:\n  type: sgs\n  iteratons: 30\n")
    (msg,) = _errors(p)
    assert msg.startswith(f"{p}:3:")
    assert "backbone.iteratons: unknown field (did you mean 'iterations'?)" in msg


def test_unknown_type_lists_the_installed_ones(tmp_path):
    p = _write(tmp_path, "c.yaml", "occupancy:\n  type: semantic_voxel\n")
    (msg,) = _errors(p)
    assert msg.startswith(f"{p}:2:9: occupancy.type: unknown type 'semantic_voxel'; installed: ")
    assert "semantic_voxels" in msg and "did you mean 'semantic_voxels'" in msg


def test_wrong_type_and_negative_resolution(tmp_path):
    p = _write(tmp_path, "c.yaml", "occupancy:\n  resolution: -0.05\ncamera:\n  width: wide\n")
    msgs = _errors(p)
    expected = f"{p}:2:15: occupancy.resolution: Input should be greater than or equal to 0.001"
    assert any(m.startswith(expected) for m in msgs)
    assert any(m.startswith(f"{p}:4:10: camera.width: Input should be a valid integer") for m in msgs)


def test_error_in_an_override_names_the_override():
    (msg,) = _errors(ROOT / "configs" / "sim.yaml", ["camera.height=0"])
    assert msg.startswith("--set camera.height=0: camera.height: Input should be greater than 0")


def test_yaml_syntax_error_names_line_and_column(tmp_path):
    p = _write(tmp_path, "c.yaml", "camera:\n  width: 640\n   height: 480\n")
    (msg,) = _errors(p)
    assert msg.startswith(f"{p}:3:") and "YAML syntax error" in msg


def test_unknown_section_and_extends(tmp_path):
    _write(tmp_path, "base.yaml", "camera:\n  width: 320\n")
    p = _write(tmp_path, "c.yaml", "extends: base.yaml\ncamra:\n  width: 1\n")
    (msg,) = _errors(p)
    assert "camra: unknown field (did you mean 'camera'?)" in msg
    ok = _write(tmp_path, "d.yaml", "extends: base.yaml\ncamera:\n  height: 240\n")
    d = dump_config(load_config(ok))
    assert (d["camera"]["width"], d["camera"]["height"]) == (320, 240)
    loop = _write(tmp_path, "loop.yaml", "extends: loop.yaml\n")
    assert "cycle" in _errors(loop)[0]


def test_changing_type_drops_the_old_plugins_options(tmp_path):
    _write(tmp_path, "base.yaml", "occupancy:\n  type: semantic_voxels\n  psi: 2.0\n")
    p = _write(tmp_path, "c.yaml", "extends: base.yaml\noccupancy:\n  type: octomap\n")
    layered = load_layers(p)
    assert layered.data["occupancy"] == {"type": "octomap"}


def test_schema_validates_the_resolved_shipped_configs():
    jsonschema = pytest.importorskip("jsonschema")
    schema = pipeline_schema()
    for path in SHIPPED:
        jsonschema.validate(dump_config(load_config(path)), schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"camera": {"width": "x"}}, schema)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "octosplat.cli", *args], capture_output=True, text=True)


def test_cli_config_show_validate_schema(tmp_path, capsys):
    from octosplat.cli import main

    assert main(["config", "show", str(ROOT / "configs" / "sim.yaml"), "--set", "backbone.iterations=7"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["backbone"]["iterations"] == 7
    assert main(["config", "validate", *map(str, SHIPPED)]) == 0
    assert capsys.readouterr().out.count(": ok") == len(SHIPPED)
    assert main(["config", "schema"]) == 0
    assert json.loads(capsys.readouterr().out)["title"]
    bad = _write(tmp_path, "bad.yaml", "planner:\n  type: grahp\n")
    r = _cli("config", "validate", str(bad))  # a real process: exit status and no traceback
    assert r.returncode == 2 and "Traceback" not in r.stderr and "did you mean 'graph'" in r.stderr


def test_committed_schema_file_is_current():
    """configs/*.yaml point editors at octosplat.schema.json; it must match the installed plugins."""
    committed = json.loads((ROOT / "octosplat.schema.json").read_text())
    assert committed == json.loads(json.dumps(pipeline_schema())), (
        "regenerate it: octosplat config schema --out octosplat.schema.json"
    )
