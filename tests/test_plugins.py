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

LAZY_PLUGIN = """
from octosplat import hookimpl


@hookimpl
def octosplat_register_segmenters(register):
    register("octosplat_lazyleaf.segmenter:LazyLeaf", name="lazy_leaf",
             config="octosplat_lazyleaf.config:LazyLeafConfig")
    register("octosplat_lazyleaf.missing:Nope", name="nope")
    register("octosplat_lazyleaf.segmenter:LazyLeaf", name="misnamed")
"""

LAZY_CONFIG = """
from typing import Literal
from pydantic import Field
from octosplat.core.interfaces import PluginConfig


class LazyLeafConfig(PluginConfig):
    type: Literal["lazy_leaf"] = "lazy_leaf"
    confidence: float = Field(0.5, ge=0, le=1, description="Confidence of every pixel.")
"""

LAZY_SEGMENTER = """
from typing import ClassVar
import numpy as np
from octosplat.core.interfaces import Segmentation, Segmenter
from octosplat_lazyleaf.config import LazyLeafConfig


class LazyLeaf(Segmenter):
    name: ClassVar[str] = "lazy_leaf"
    Config = LazyLeafConfig

    def segment(self, frame):
        shape = frame.depth.shape
        return Segmentation(np.full(shape, 2, np.int64), np.full(shape, self.config.confidence, np.float32))
"""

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


def _make_dist(root: Path, name: str, code: str, **modules: str) -> Path:
    pkg = name.replace("-", "_")
    d = root / name
    (d / pkg).mkdir(parents=True)
    (d / pkg / "__init__.py").write_text("")
    (d / pkg / "plugin.py").write_text(textwrap.dedent(code))
    for module, text in modules.items():
        (d / pkg / f"{module}.py").write_text(textwrap.dedent(text))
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
        _make_dist(root, "octosplat-lazyleaf", LAZY_PLUGIN, config=LAZY_CONFIG, segmenter=LAZY_SEGMENTER),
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


def _run(site: Path, code: str, check: bool = True, **env: str) -> subprocess.CompletedProcess:
    e = dict(os.environ, PYTHONPATH=str(site), **env)
    for var in ("OCTOSPLAT_PLUGINS", "OCTOSPLAT_DISABLE_PLUGINS"):
        if var not in env:
            e.pop(var, None)
    return subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=check)


LIST = "from octosplat.cli import main; main(['plugins', '--json'])"
CHECK = "from octosplat.cli import main; raise SystemExit(main(['plugins', '--json', '--check']))"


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


def test_lazy_components_are_listed_by_name_and_imported_on_first_use(site):
    code = textwrap.dedent(
        """
        import json, sys
        from octosplat.plugins import get_registry
        reg = get_registry()
        seen = {"names": [n for n in reg.names("segmenter") if n in ("lazy_leaf", "nope", "misnamed")]}
        seen["imported_after_names"] = "octosplat_lazyleaf.segmenter" in sys.modules
        seen["config"] = reg.entry("segmenter", "lazy_leaf").config().__name__
        seen["imported_after_config"] = "octosplat_lazyleaf.segmenter" in sys.modules
        cls = reg.get("segmenter", "lazy_leaf")
        seen["class"] = f"{cls.__module__}:{cls.__name__}"
        seen["configs"] = [c.__name__ for c in reg.configs("segmenter") if "Lazy" in c.__name__]
        for name in ("nope", "misnamed"):
            try:
                reg.get("segmenter", name)
            except Exception as e:
                seen[name] = f"{type(e).__name__}: {e}"
        seen["component_errors"] = sorted(reg.plugins["octosplat_lazyleaf"].component_errors)
        print(json.dumps(seen))
        """
    )
    seen = json.loads(_run(site, code).stdout)
    assert seen["names"] == ["lazy_leaf", "misnamed", "nope"]
    assert seen["imported_after_names"] is False
    # the config lives in a module of its own: the schema does not need the class's module
    assert seen["config"] == "LazyLeafConfig" and seen["imported_after_config"] is False
    assert seen["class"] == "octosplat_lazyleaf.segmenter:LazyLeaf"
    assert seen["configs"] == ["LazyLeafConfig"]  # the broken entries are left out, not fatal
    assert seen["nope"].startswith("PluginError: segmenter 'nope' of plugin 'octosplat_lazyleaf'")
    assert "octosplat_lazyleaf.missing:Nope" in seen["nope"] and "ModuleNotFoundError" in seen["nope"]
    assert "registered as 'misnamed'" in seen["misnamed"] and "'lazy_leaf'" in seen["misnamed"]
    assert seen["component_errors"] == ["segmenter misnamed", "segmenter nope"]


def test_plugins_check_imports_every_component_and_fails_on_a_broken_one(site):
    listed = _run(site, "from octosplat.cli import main; raise SystemExit(main(['plugins', '--json']))")
    lazy = {p["name"]: p for p in json.loads(listed.stdout)["plugins"]}["octosplat_lazyleaf"]
    assert lazy["registered"] == {"segmenter": ["lazy_leaf", "nope", "misnamed"]}
    assert lazy["error"] is None and lazy["component_errors"] == {}
    checked = _run(site, CHECK, check=False)
    assert checked.returncode == 1
    plugins = {p["name"]: p for p in json.loads(checked.stdout)["plugins"]}
    errors = plugins["octosplat_lazyleaf"]["component_errors"]
    assert sorted(errors) == ["segmenter misnamed", "segmenter nope"]
    assert plugins["sgs"]["component_errors"] == {} and plugins["octosplat_allleaf"]["component_errors"] == {}
    only_good = _run(site, CHECK, check=False, OCTOSPLAT_PLUGINS="octosplat-allleaf,sgs")
    assert only_good.returncode == 0, only_good.stderr


def _hook_module(name: str, **hooks):
    import types

    from octosplat import hookimpl

    m = types.ModuleType(name)
    for hook_name, fn in hooks.items():
        fn.__name__ = hook_name
        setattr(m, hook_name, hookimpl(fn))
    return m


def test_denied_and_failed_plugins_are_blocked_in_the_plugin_manager():
    from octosplat.plugins import PluginInfo, Registry

    calls = []
    reg = Registry()
    reg.block("denied")
    denied = _hook_module("denied", octosplat_register_planners=lambda register: calls.append("denied"))
    assert reg.add_plugin(denied, PluginInfo("denied", "d", "0", "m")) is False
    assert reg.manager.get_plugin("denied") is None and "denied" not in reg.plugins and calls == []

    def boom(register):
        raise RuntimeError("hook exploded")

    boom_module = _hook_module("boom", octosplat_register_planners=boom)
    assert reg.add_plugin(boom_module, PluginInfo("boom", "b", "0", "m"))
    assert reg.plugins["boom"].error == "RuntimeError: hook exploded"
    assert reg.is_blocked("boom") and reg.manager.get_plugin("boom") is None
    misspelled = _hook_module("typo", octosplat_register_planner=lambda register: None)
    assert reg.add_plugin(misspelled, PluginInfo("typo", "t", "0", "m")) is False
    assert "unknown hook 'octosplat_register_planner'" in reg.plugins["typo"].error
    assert reg.is_blocked("typo")
    reg.manager.check_pending()  # the rejected hook left nothing behind


def test_registration_is_validated_when_registered():
    from octosplat.plugins import PluginInfo, Registry

    def module(*args, **kwargs):
        return _hook_module("m", octosplat_register_planners=lambda register: register(*args, **kwargs))

    cases = {
        "no_name": (("pkg.mod:Planner",), {}, "with name="),
        "bad_target": (("pkg.mod.Planner",), {"name": "p"}, "not 'package.module:Class'"),
        "not_a_class": ((42,), {"name": "p"}, "register a class or a 'module:Class' string"),
    }
    for plugin, (args, kwargs, message) in cases.items():
        reg = Registry()
        reg.add_plugin(module(*args, **kwargs), PluginInfo(plugin, plugin, "0", "m"))
        assert message in reg.plugins[plugin].error, (plugin, reg.plugins[plugin].error)
        assert reg.names("planner") == []


def test_one_plugins_failing_command_hook_does_not_stop_the_others():
    import argparse

    from octosplat.plugins import PluginInfo, Registry

    def bad(subparsers):
        raise RuntimeError("no commands today")

    def good(subparsers):
        subparsers.add_parser("hello").set_defaults(func=lambda args: 7)

    reg = Registry()
    reg.add_plugin(_hook_module("bad", octosplat_register_commands=bad), PluginInfo("bad", "b", "0", "m"))
    reg.add_plugin(_hook_module("good", octosplat_register_commands=good), PluginInfo("good", "g", "0", "m"))
    parser = argparse.ArgumentParser()
    reg.add_commands(parser.add_subparsers(dest="command"))
    assert parser.parse_args(["hello"]).func(None) == 7
