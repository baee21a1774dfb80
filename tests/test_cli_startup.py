"""The command line starts without the heavy libraries, and ``python -m octosplat`` is the CLI."""

import json
import os
import subprocess
import sys
from pathlib import Path

import octosplat

HEAVY = ("torch", "open3d", "sklearn")

# Runs the CLI in a fresh interpreter, then prints which modules it had imported.
PROBE = """
import json, sys
from octosplat.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as e:
    code = e.code
print("\\nMODULES " + json.dumps(sorted(sys.modules)))
raise SystemExit(code)
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    for var in ("OCTOSPLAT_PLUGINS", "OCTOSPLAT_DISABLE_PLUGINS"):
        env.pop(var, None)
    return env


def _probe(*argv: str) -> tuple[str, set[str]]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], env=_env(), capture_output=True, text=True, check=True
    ).stdout
    text, _, modules = out.rpartition("\nMODULES ")
    return text, set(json.loads(modules))


def test_help_imports_no_heavy_library_and_lists_plugin_commands():
    text, modules = _probe("--help")
    assert [m for m in HEAVY if m in modules] == []
    # the plugins' commands hooks ran: their sub-commands are listed
    for command in ("plugins", "config", "run", "sim", "segmenter"):
        assert command in text


def test_plugin_command_help_does_not_import_its_implementation():
    text, modules = _probe("segmenter", "train", "--help")
    assert "--steps" in text
    assert "octosplat_segmenters.train" not in modules
    assert [m for m in HEAVY if m in modules] == []


def test_plugins_listing_imports_no_lazily_registered_component():
    text, modules = _probe("plugins", "--json")
    plugins = {p["name"]: p for p in json.loads(text)["plugins"]}
    assert plugins["sgs"]["registered"] == {"backbone": ["sgs"]}
    assert plugins["sim"]["registered"]["scene"] == ["greenhouse", "lab", "greenhouse_pots"]
    assert "pixel_classifier" in plugins["segmenters"]["registered"]["segmenter"]
    component_modules = (
        "octosplat_sgs.backbone",
        "octosplat_segmenters.oracle",
        "octosplat_segmenters.pixel_classifier",
        "octosplat.sim.scenes",
        "octosplat.gains.osamcep",
        "octosplat.occupancy.semantic_voxels",
        "octosplat.transport.zenoh_transport",
        "octosplat.robot.executor",
    )
    assert [m for m in component_modules if m in modules] == []
    assert "open3d" not in modules and "sklearn" not in modules


def test_python_dash_m_runs_the_same_cli_as_the_console_script():
    def run(*cmd: str) -> subprocess.CompletedProcess:
        return subprocess.run(list(cmd), env=_env(), capture_output=True, text=True, check=True)

    version = run(sys.executable, "-m", "octosplat", "--version").stdout.strip()
    assert version == f"octosplat {octosplat.__version__}"
    listed = run(sys.executable, "-m", "octosplat", "plugins", "--json").stdout
    assert "sgs" in {p["name"] for p in json.loads(listed)["plugins"]}
    script = Path(sys.executable).with_name("octosplat")
    if script.exists():  # the console script installed beside this interpreter
        assert run(str(script), "plugins", "--json").stdout == listed
    bad = subprocess.run(
        [sys.executable, "-m", "octosplat", "run", "--set", "x=1"], env=_env(), capture_output=True, text=True
    )
    assert bad.returncode == 2 and "CONFIG is required" in bad.stderr
