"""``octosplat new-plugin backbone NAME`` writes a distribution that pip installs, that OctoSplat
finds through its entry point, that passes the conformance kit and that a pipeline maps with.

The scaffold is installed into a temporary ``--target`` folder (never into this environment) and
every check runs in a subprocess with that folder on ``PYTHONPATH``; nothing needs the network.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from octosplat.cli import main
from octosplat.core.errors import ValidationError
from octosplat.scaffold import (
    backbone_plugin_names,
    new_backbone_plugin,
    render_backbone_plugin,
    validate_backbone_name,
)
from octosplat.splat.conformance import BackboneConformance, conformance_checks

ROOT = Path(__file__).resolve().parents[2]
NAME = "scaffold_blobs"
FILES = {
    "pyproject.toml",
    "README.md",
    "octosplat_scaffold_blobs/__init__.py",
    "octosplat_scaffold_blobs/config.py",
    "octosplat_scaffold_blobs/backbone.py",
    "octosplat_scaffold_blobs/plugin.py",
    "tests/test_conformance.py",
}


def _run(cmd: list[str], env: dict[str, str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def _files(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(scaffold folder, the files it was written with, environment with the installed scaffold on
    PYTHONPATH, work folder)."""
    work = tmp_path_factory.mktemp("new_plugin")
    env = {k: v for k, v in os.environ.items() if k not in ("OCTOSPLAT_PLUGINS", "OCTOSPLAT_DISABLE_PLUGINS")}
    _run([sys.executable, "-m", "octosplat", "new-plugin", "backbone", NAME], env, work)
    folder = work / f"octosplat-{NAME}"
    written = _files(folder)  # before pip builds in it
    site = work / "site"
    pip = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index"]
    _run([*pip, "--no-cache-dir", "--target", str(site), str(folder)], env, work)
    env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [env.get("PYTHONPATH")])])
    return folder, written, env, work


def test_scaffold_holds_the_distribution_files(installed):
    folder, written, _, _ = installed
    assert written == FILES
    for rel in FILES:
        text = (folder / rel).read_text()
        assert "${" not in text, f"{rel} has an unfilled placeholder"
        if rel.endswith(".py"):
            ast.parse(text, rel)
    pyproject = (folder / "pyproject.toml").read_text()
    assert '[project.entry-points.octosplat]\nscaffold_blobs = "octosplat_scaffold_blobs.plugin"' in pyproject
    assert 'name = "octosplat-scaffold-blobs"' in pyproject


def test_installed_scaffold_is_listed_by_octosplat_plugins(installed):
    _, _, env, work = installed
    out = _run([sys.executable, "-m", "octosplat", "plugins", "--json"], env, work).stdout
    plugins = {p["name"]: p for p in json.loads(out)["plugins"]}
    plugin = plugins[NAME]
    assert plugin["distribution"] == "octosplat-scaffold-blobs" and plugin["error"] is None
    assert plugin["registered"] == {"backbone": [NAME]}
    assert plugins["sgs"]["registered"] == {"backbone": ["sgs"]}  # the bundled ones still load


def test_installed_scaffold_passes_the_conformance_kit(installed):
    _, _, env, work = installed
    out = _run([sys.executable, "-m", "octosplat.splat.conformance", NAME], env, work).stdout
    checks = len(conformance_checks(BackboneConformance()))
    assert f"{checks} passed, 0 failed" in out, out


def test_scaffold_test_file_runs_the_kit_under_pytest(installed):
    folder, _, env, _ = installed
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"]
    out = _run(cmd, env, folder).stdout
    checks = len(conformance_checks(BackboneConformance()))
    assert f"{checks} passed" in out, out


@pytest.mark.slow
def test_smoke_pipeline_maps_with_the_scaffolded_backbone(installed):
    _, _, env, work = installed
    out = work / "run"
    cmd = [sys.executable, "-m", "octosplat", "run", str(ROOT / "configs" / "smoke.yaml")]
    cmd += ["--set", f"backbone.type={NAME}", "--out", str(out), "--no-progress"]
    _run(cmd, env, work)
    assert f"type: {NAME}" in (out / "config.yaml").read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["viewpoints"] == 4 and metrics["num_gaussians"] > 1000
    assert 0.0 <= metrics["f1"] <= 1.0


def _methods(source: str, class_name: str) -> dict[str, str]:
    """{method name: AST dump of its body without the docstring} of ``class_name`` in ``source``."""
    (cls,) = [n for n in ast.walk(ast.parse(source)) if isinstance(n, ast.ClassDef) and n.name == class_name]
    out = {}
    for node in cls.body:
        if isinstance(node, ast.FunctionDef):
            body = node.body[1:] if ast.get_docstring(node) is not None else node.body
            out[node.name] = ast.dump(ast.Module(body=body, type_ignores=[]))
    return out


def test_scaffolded_backbone_is_the_guide_backbone():
    """The scaffold's model is the guide's ``LogitBlobs``, method for method (docstrings aside)."""
    guide = (ROOT / "docs" / "writing-plugins.md").read_text()
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", guide, re.S) if "class LogitBlobs" in b]
    names = backbone_plugin_names("logit_blobs")
    scaffold = render_backbone_plugin(names)[f"{names.package}/backbone.py"]
    expected = _methods(block, "LogitBlobs")
    assert len(expected) == 9 and _methods(scaffold, names.backbone_class) == expected


# ----------------------------------------------------------------------------- names and folders


@pytest.mark.parametrize(
    "bad, expected",
    [
        ("2blobs", "Python identifier"),
        ("my-blobs", "Python identifier"),
        ("_blobs", "starting with a letter"),
        ("blöbs", "ASCII"),
        ("", "Python identifier"),
        ("class", "keyword"),
        ("sgs", "no installed backbone"),
        ("gs3lam", "no installed backbone"),
        ("splat", "no installed plugin"),
    ],
)
def test_bad_names_are_refused_naming_the_value(bad, expected, tmp_path):
    with pytest.raises(ValidationError) as err:
        new_backbone_plugin(bad, tmp_path / "out")
    assert repr(bad) in str(err.value) and expected in str(err.value)
    assert not (tmp_path / "out").exists()


def test_names_derived_from_the_registry_name():
    names = validate_backbone_name("my_blobs")
    assert names == backbone_plugin_names("my_blobs")
    assert (names.package, names.distribution) == ("octosplat_my_blobs", "octosplat-my-blobs")
    assert (names.backbone_class, names.config_class) == ("MyBlobsBackbone", "MyBlobsConfig")


def test_existing_folder_is_never_overwritten(tmp_path):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    with pytest.raises(ValidationError, match="non-empty folder") as err:
        new_backbone_plugin("my_blobs", folder)
    assert str(folder) in str(err.value)
    assert _files(folder) == {"notes.txt"} and (folder / "notes.txt").read_text() == "keep me"
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ValidationError, match="it is a file"):
        new_backbone_plugin("my_blobs", afile)
    assert afile.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "mine"]  # no staging left


def test_empty_folder_and_default_folder(tmp_path, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert new_backbone_plugin("my_blobs", empty) == empty
    assert _files(empty) == {f.replace("scaffold_blobs", "my_blobs") for f in FILES}
    monkeypatch.chdir(tmp_path)
    assert new_backbone_plugin("other_blobs") == tmp_path / "octosplat-other_blobs"
    assert "octosplat_other_blobs/backbone.py" in _files(tmp_path / "octosplat-other_blobs")


def test_scaffolding_imports_no_heavy_library(tmp_path):
    probe = (
        "import sys; from octosplat.cli import main; code = main(sys.argv[1:]); "
        "print(sorted(m for m in ('torch', 'open3d', 'sklearn') if m in sys.modules)); raise SystemExit(code)"
    )
    cmd = [sys.executable, "-c", probe, "new-plugin", "backbone", "light_blobs", "--dir", str(tmp_path / "p")]
    out = _run(cmd, dict(os.environ), tmp_path).stdout
    assert out.strip().endswith("[]") and (tmp_path / "p" / "octosplat_light_blobs" / "backbone.py").exists()


def test_cli_reports_bad_input_without_a_traceback(tmp_path, capsys):
    assert main(["new-plugin", "backbone", "sgs", "--dir", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: backbone name: got 'sgs'") and "Traceback" not in err
    assert main(["new-plugin", "backbone", "fine_name", "--dir", str(tmp_path / "ok")]) == 0
    assert "wrote" in capsys.readouterr().out and (tmp_path / "ok" / "pyproject.toml").exists()
    assert main(["new-plugin", "backbone", "fine_name", "--dir", str(tmp_path / "ok")]) == 2
    assert "non-empty folder" in capsys.readouterr().err
