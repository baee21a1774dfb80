"""The backbone of docs/writing-plugins.md, exactly as written, passes the conformance kit (run the
way the guide says) and is selected by a pipeline config."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

from octosplat.config.loader import Layered
from octosplat.config.pipeline import validate
from octosplat.plugins import PluginInfo, load_registry
from octosplat.splat import conformance

GUIDE = Path(__file__).parents[2] / "docs" / "writing-plugins.md"


def _doc_block(first_line: str) -> str:
    blocks = [
        b for b in re.findall(r"```python\n(.*?)```", GUIDE.read_text(), re.S) if b.startswith(first_line)
    ]
    assert len(blocks) == 1, first_line
    return blocks[0]


@pytest.fixture(scope="module")
def guide_registry():
    """The installed plugins plus the guide's ``my_octosplat_blobs`` plugin, loaded from its text."""
    package, backbone, hooks = (types.ModuleType(n) for n in ("my_octosplat_blobs", "backbone", "plugin"))
    package.__path__ = []
    backbone.__name__ = "my_octosplat_blobs.backbone"
    saved = {k: sys.modules.get(k) for k in ("my_octosplat_blobs", "my_octosplat_blobs.backbone")}
    sys.modules["my_octosplat_blobs"] = package
    sys.modules["my_octosplat_blobs.backbone"] = backbone
    exec(_doc_block("# my_octosplat_blobs/backbone.py"), backbone.__dict__)
    exec(_doc_block("# my_octosplat_blobs/plugin.py"), hooks.__dict__)
    reg = load_registry()
    assert reg.add_plugin(
        hooks, PluginInfo("blobs", "my-octosplat-blobs", "0.1.0", "my_octosplat_blobs.plugin")
    )
    yield reg
    for k, v in saved.items():
        if v is None:
            sys.modules.pop(k, None)
        else:
            sys.modules[k] = v


def test_the_documented_backbone_passes_the_kit(guide_registry, monkeypatch, capsys):
    monkeypatch.setattr(conformance, "get_registry", lambda: guide_registry)
    namespace: dict = {}
    exec(_doc_block("# my_octosplat_blobs/tests/test_conformance.py"), namespace)
    kit = namespace["TestLogitBlobs"]()
    assert kit.backbone_class().__module__ == "my_octosplat_blobs.backbone"
    assert conformance.run_conformance(kit) == {}
    assert conformance.main(["logit_blobs"]) == 0
    out = capsys.readouterr().out
    assert f"{len(conformance.conformance_checks(kit))} passed, 0 failed" in out


def test_the_documented_backbone_is_selected_by_a_config(guide_registry):
    layered = Layered(
        data={"backbone": {"type": "logit_blobs", "mixins": ["robust_mapping", "background_pruning"]}}
    )
    config = validate(layered, guide_registry)
    backbone = guide_registry.build("backbone", config.backbone)
    assert backbone.name == "logit_blobs" and backbone.mixin_names == ["robust_mapping", "background_pruning"]
