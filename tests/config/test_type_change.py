"""Changing a plugin section's type (in an overlay or with --set) keeps the fields the new plugin
also has, drops the others with a warning naming them, and never depends on the order of --set;
mixin entries are resolved (and their errors located) by the backbone config alone."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import ClassVar, Literal

import pytest
from pydantic import Field

from octosplat import hookimpl
from octosplat.config import dump_config, load_config
from octosplat.config.loader import load_layers
from octosplat.config.pipeline import validate
from octosplat.core.errors import ConfigError
from octosplat.core.interfaces import PluginConfig
from octosplat.plugins import PluginInfo, get_registry, load_registry
from octosplat.splat.backbone import BackboneConfig

ROOT = Path(__file__).resolve().parents[2]
SGS = get_registry().get("backbone", "sgs")


class TinyRates(PluginConfig):
    """Learning rates of the tiny backbone."""

    means: float = Field(1e-4, ge=0.0, description="Centres.")


class TinyConfig(BackboneConfig):
    """A second backbone type: the shared fields, and learning rates for its centres only."""

    type: Literal["tiny"] = "tiny"
    lr: TinyRates = Field(default_factory=TinyRates, description="Learning rates.")


class Tiny(SGS):
    name: ClassVar[str] = "tiny"
    Config = TinyConfig


class _TinyPlugin:
    @staticmethod
    @hookimpl
    def octosplat_register_backbones(register):
        register(Tiny, name="tiny")


@pytest.fixture(scope="module")
def registry():
    """The installed plugins plus the ``tiny`` backbone."""
    reg = load_registry()
    assert reg.add_plugin(_TinyPlugin, PluginInfo("tiny", "tiny-backbone", "0.1.0", "tests"))
    return reg


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _load(path, overrides=(), registry=None):
    from octosplat.config.loader import apply_overrides

    layered = load_layers(path)
    apply_overrides(layered, list(overrides))
    return validate(layered, registry)


def test_set_type_and_a_field_in_either_order_give_the_same_config(tmp_path, registry, caplog):
    base = _write(
        tmp_path,
        "base.yaml",
        "extends: " + str(ROOT / "configs" / "smoke.yaml") + "\n"
        "backbone:\n  type: sgs\n  keyframe_window: 5\n  lr:\n    means: 2.0e-5\n    colors: 0.01\n",
    )
    sets = ["backbone.type=tiny", "backbone.iterations=7"]
    with caplog.at_level(logging.WARNING, logger="octosplat.config.pipeline"):
        a = dump_config(_load(base, sets, registry))
        b = dump_config(_load(base, sets[::-1], registry))
    assert a == b
    backbone = a["backbone"]
    assert backbone["type"] == "tiny" and backbone["iterations"] == 7
    assert backbone["downscale"] == 1 and backbone["keyframe_window"] == 5  # from smoke.yaml, base.yaml
    assert [m["type"] for m in backbone["mixins"]] == ["robust_mapping", "background_pruning"]
    assert backbone["lr"] == {"means": 2.0e-5}
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 2 and all("backbone.lr.colors" in w for w in warnings)
    assert all("'sgs' to 'tiny'" in w and "--set backbone.type=tiny" in w for w in warnings)
    assert all("backbone.lr.means" not in w and "iterations" not in w for w in warnings)


def test_switching_back_restores_the_first_plugins_fields(tmp_path, registry):
    _write(tmp_path, "base.yaml", "backbone:\n  type: sgs\n  lr:\n    colors: 0.01\n")
    _write(tmp_path, "there.yaml", "extends: base.yaml\nbackbone:\n  type: tiny\n  iterations: 9\n")
    back = _write(tmp_path, "back.yaml", "extends: there.yaml\nbackbone:\n  type: sgs\n")
    config = dump_config(_load(back, registry=registry))["backbone"]
    assert config["type"] == "sgs" and config["iterations"] == 9 and config["lr"]["colors"] == 0.01


def test_an_overlay_changing_the_scene_keeps_shared_fields_and_warns_about_the_rest(tmp_path, caplog):
    _write(tmp_path, "base.yaml", "scene:\n  type: greenhouse\n  row: 2\n  replica: 3\n  seed: 5\n")
    p = _write(tmp_path, "lab.yaml", "extends: base.yaml\nscene:\n  type: lab\n  plant_spacing: 0.3\n")
    with caplog.at_level(logging.WARNING, logger="octosplat.config.pipeline"):
        scene = dump_config(load_config(p))["scene"]
    assert scene["type"] == "lab" and (scene["replica"], scene["seed"], scene["plant_spacing"]) == (3, 5, 0.3)
    assert "row" not in scene
    (warning,) = [r.getMessage() for r in caplog.records]
    assert warning.startswith(f"{p}:3:9: scene.type changed from 'greenhouse' to 'lab': dropped scene.row")
    assert "replica" not in warning and "seed" not in warning


def test_set_scene_type_on_a_shipped_config_in_either_order(caplog):
    sim = ROOT / "configs" / "sim.yaml"
    sets = ["scene.type=lab", "scene.replica=2"]
    a, b = (dump_config(load_config(sim, s))["scene"] for s in (sets, sets[::-1]))
    assert a == b and a["type"] == "lab" and a["replica"] == 2 and "row" not in a


def test_a_carried_field_keeps_its_source_for_errors(tmp_path):
    _write(tmp_path, "base.yaml", "scene:\n  type: greenhouse\n  row: 2\n  seed: many\n")
    p = _write(tmp_path, "lab.yaml", "extends: base.yaml\nscene:\n  type: lab\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    (msg,) = e.value.messages
    assert msg.startswith(f"{tmp_path / 'base.yaml'}:4:9: scene.seed: ")


def test_fields_set_with_the_new_type_are_still_checked(tmp_path):
    _write(tmp_path, "base.yaml", "scene:\n  type: greenhouse\n  row: 2\n")
    p = _write(tmp_path, "lab.yaml", "extends: base.yaml\nscene:\n  type: lab\n  row: 3\n")
    with pytest.raises(ConfigError, match="scene.row: unknown field"):
        load_config(p)


def test_naming_the_default_type_keeps_every_field_so_typos_are_reported(tmp_path, caplog):
    p = _write(tmp_path, "c.yaml", "occupancy:\n  resolution: 0.1\n  growht: 2.0\n")
    with pytest.raises(ConfigError, match="occupancy.growht: unknown field"):
        load_config(p, ["occupancy.type=semantic_voxels"])
    ok = _write(tmp_path, "d.yaml", "occupancy:\n  resolution: 0.1\n  growth: 2.0\n")
    with caplog.at_level(logging.WARNING, logger="octosplat.config.pipeline"):
        occupancy = dump_config(load_config(ok, ["occupancy.type=octomap"]))["occupancy"]
    assert occupancy["type"] == "octomap" and occupancy["resolution"] == 0.1
    (warning,) = [r.getMessage() for r in caplog.records]
    assert "from 'semantic_voxels' to 'octomap': dropped occupancy.growth" in warning


def test_the_same_key_set_twice_takes_the_last_value():
    sim = ROOT / "configs" / "sim.yaml"
    config = dump_config(load_config(sim, ["backbone.iterations=3", "backbone.iterations=4"]))
    assert config["backbone"]["iterations"] == 4


# ----------------------------------------------------------------------------- mixin entries


def test_the_backbone_section_is_the_plugins_own_config():
    config = load_config(ROOT / "configs" / "smoke.yaml")
    assert type(config.backbone) is SGS.Config
    assert [type(m).__name__ for m in config.backbone.mixins] == [
        "RobustMappingConfig",
        "BackgroundPruningConfig",
    ]


def test_an_error_inside_a_mixin_names_its_file_line_and_field(tmp_path):
    p = _write(
        tmp_path, "c.yaml", "backbone:\n  type: sgs\n  mixins:\n    - type: robust_mapping\n      tua: 0.3\n"
    )
    with pytest.raises(ConfigError) as e:
        load_config(p)
    (msg,) = e.value.messages
    assert msg.startswith(f"{p}:5:12: backbone.mixins.0.tua: unknown field (did you mean 'tau'?)")
    with pytest.raises(ConfigError, match=r"backbone.mixins.0: no mixin named 'robus_mapping'"):
        load_config(p, ["backbone.mixins=[robus_mapping]"])
    with pytest.raises(
        ConfigError, match=r"backbone.mixins.1.threshold: Input should be less than or equal to 1"
    ):
        load_config(p, ["backbone.mixins=[robust_mapping, {type: background_pruning, threshold: 2}]"])
