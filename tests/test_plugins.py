"""Plugin discovery through real entry points of really installed distributions."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

GOOD = '''
from typing import ClassVar, Literal
import numpy as np
from pydantic import Field
from octosplat import hookimpl
from octosplat.core.interfaces import PluginConfig, Segmentation, Segmenter


class AllLeaf(Segmenter):
    """Labels every pixel as leaf with a configurable confidence."""

    name: ClassVar[str] = "all_leaf"

    class Config(PluginConfig):
        type: Literal["all_leaf"] = "all_leaf"
        confidence: float = Field(0.9, ge=0, le=1, description="Confidence of every pixel.")

    def segment(self, frame):
        shape = frame.depth.shape
        return Segmentation(np.full(shape, 2, np.int64), np.full(shape, self.config.confidence, np.float32))


@hookimpl
def octosplat_register_segmenters(register):
    register(AllLeaf)
'''

BROKEN_IMPORT = "import this_module_does_not_exist_anywhere\n"

MISSPELLED = """
from octosplat import hookimpl

@hookimpl
def octosplat_register_segmenter(register):  # missing the final s
    pass
"""

BAD_ARGS = """
from octosplat import hookimpl

@hookimpl
def octosplat_register_planners(register, extra):
    pass
"""


def _make_dist(root: Path, name: str, code: str) -> Path:
    pkg = name.replace("-", "_")
    d = root / name
    (d / pkg).mkdir(parents=True)
    (d / pkg / "__init__.py").write_text("")
    (d / pkg / "plugin.py").write_text(textwrap.dedent(code))
    (d / "pyproject.toml").write_text(
        textwrap.dedent(
            f"""
            [build-system]
            requires = ["setuptools>=68"]
            build-backend = "setuptools.build_meta"
            [project]
            name = "{name}"
            version = "1.2.3"
            [project.entry-points.octosplat]
            {pkg} = "{pkg}.plugin"
            [tool.setuptools]
            packages = ["{pkg}"]
            """
        )
    )
    return d


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dists")
    target = tmp_path_factory.mktemp("site")
    dists = [
        _make_dist(root, "octosplat-allleaf", GOOD),
        _make_dist(root, "octosplat-broken", BROKEN_IMPORT),
        _make_dist(root, "octosplat-misspelled", MISSPELLED),
        _make_dist(root, "octosplat-badargs", BAD_ARGS),
    ]
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "-q",
        "--no-deps",
        "--no-build-isolation",
        "--target",
        str(target),
    ] + [str(d) for d in dists]
    subprocess.run(cmd, check=True, capture_output=True)
    return target


def _run(site: Path, code: str, **env: str) -> subprocess.CompletedProcess:
    e = dict(os.environ, PYTHONPATH=str(site), **env)
    for var in ("OCTOSPLAT_PLUGINS", "OCTOSPLAT_DISABLE_PLUGINS"):
        if var not in env:
            e.pop(var, None)
    return subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True)


LIST = "from octosplat.cli import main; main(['plugins', '--json'])"


def _plugins(site: Path, **env: str) -> dict[str, dict]:
    out = _run(site, LIST, **env).stdout
    return {p["name"]: p for p in json.loads(out)["plugins"]}


def test_installed_plugin_is_found_listed_and_used(site):
    plugins = _plugins(site)
    p = plugins["octosplat_allleaf"]
    assert p["distribution"] == "octosplat-allleaf" and p["version"] == "1.2.3"
    assert p["registered"] == {"segmenter": ["all_leaf"]} and p["error"] is None
    code = textwrap.dedent(
        """
        import numpy as np
        from octosplat.plugins import get_registry
        from octosplat.core.types import CameraIntrinsics, Frame
        reg = get_registry()
        cls = reg.get("segmenter", "all_leaf")
        seg = cls(cls.Config(confidence=0.25))
        f = Frame(np.zeros((2, 3, 3), np.uint8), np.ones((2, 3), np.float32),
                  CameraIntrinsics(3, 2, 2.0, 2.0, 1.5, 1.0), np.eye(4))
        s = seg.segment(f)
        print(int(s.labels.sum()), float(s.confidence.max()))
        """
    )
    assert _run(site, code).stdout.split() == ["12", "0.25"]


def test_broken_plugins_are_reported_and_do_not_stop_the_rest(site):
    plugins = _plugins(site)
    assert "import failed" in plugins["octosplat_broken"]["error"]
    assert "this_module_does_not_exist_anywhere" in plugins["octosplat_broken"]["error"]
    assert "octosplat_register_segmenter" in plugins["octosplat_misspelled"]["error"]
    assert "unknown hook" in plugins["octosplat_misspelled"]["error"]
    assert "extra" in plugins["octosplat_badargs"]["error"]
    assert plugins["octosplat_allleaf"]["error"] is None
    # the bundled distributions load alongside
    assert plugins["sgs"]["distribution"] == "octosplat-sgs" and plugins["sgs"]["error"] is None


def test_allow_and_deny_lists(site):
    only = _plugins(site, OCTOSPLAT_PLUGINS="octosplat-allleaf")
    assert list(only) == ["octosplat_allleaf"]
    none = _plugins(site, OCTOSPLAT_PLUGINS="")
    assert none == {}
    denied = _plugins(site, OCTOSPLAT_DISABLE_PLUGINS="octosplat_allleaf,octosplat-broken")
    assert "octosplat_allleaf" not in denied and "octosplat_broken" not in denied
    assert "octosplat_misspelled" in denied


def test_bundled_plugin_distributions_are_installed():
    import importlib.metadata as md

    eps = {ep.name: ep.dist.name for ep in md.entry_points(group="octosplat")}
    for name in ("sgs", "surfel2d", "gs3lam", "segmenters"):
        assert eps[name] == f"octosplat-{name}"


def test_registry_rejects_invalid_components():
    import types
    from typing import Literal

    from octosplat import hookimpl
    from octosplat.core.interfaces import PluginConfig
    from octosplat.plugins import PluginInfo, Registry

    class NoLiteral:
        name = "x"

        class Config(PluginConfig):
            type: str = "x"

    class Dup:
        name = "dup"

        class Config(PluginConfig):
            type: Literal["dup"] = "dup"

    def module(*classes):
        m = types.ModuleType("m")

        @hookimpl
        def octosplat_register_planners(register):
            for c in classes:
                register(c)

        m.octosplat_register_planners = octosplat_register_planners
        return m

    reg = Registry()
    reg.add_plugin(module(NoLiteral), PluginInfo("a", "a", "0", "m"))
    assert "Literal" in reg.plugins["a"].error and reg.names("planner") == []
    reg.add_plugin(module(Dup), PluginInfo("b", "b", "0", "m"))
    reg.add_plugin(module(Dup), PluginInfo("c", "c", "0", "m"))
    assert "already registered by plugin 'b'" in reg.plugins["c"].error
    assert reg.names("planner") == ["dup"]
    with pytest.raises(Exception, match="no planner named 'nope'; installed: dup"):
        reg.get("planner", "nope")
