"""The GPU check travels whole: its script parses, its wheels close gsplat's and the splat modules'
dependencies, and its benchmark runs (CPU part only where there is no CUDA) and reports every figure."""

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
WHEELS = ROOT / "gpu_wheels"
SCRIPT = ROOT / "scripts" / "gpu_check.sh"
# what the GPU machine's own Python provides (a CUDA torch and its numpy)
PROVIDED = {"torch", "numpy"}


def _name(text: str) -> str:
    return re.sub(r"[-_.]+", "-", text).lower()


def _requirements(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as zf:
        meta = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        lines = zf.read(meta).decode().splitlines()
    needs = set()
    for line in lines:
        if not line.startswith("Requires-Dist:"):
            continue
        req, _, marker = line.split(":", 1)[1].partition(";")
        if "extra ==" in marker or 'python_version < "3.8"' in marker:
            continue
        needs.add(_name(re.split(r"[\s<>=!~(\[]", req.strip(), maxsplit=1)[0]))
    return needs


def test_script_parses():
    out = subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_embedded_python_compiles():
    text = SCRIPT.read_text()
    snippets = re.findall(r"<<'PYEOF'\n(.*?)\nPYEOF", text, re.S)
    snippets += re.findall(r"\"\$PY\" -c '\n(.*?)'", text, re.S)
    assert len(snippets) >= 5  # install fallback, env report, two builds, summary
    for code in snippets:
        compile(code, "gpu_check.sh", "exec")


def test_wheels_are_small_committed_and_close_the_dependencies():
    wheels = sorted(WHEELS.glob("*.whl"))
    names = {_name(w.name.split("-")[0]) for w in wheels}
    assert "gsplat" in names and "pydantic" in names and "ninja" in names
    assert any(re.match(r"gsplat-[^-]+-py3-none-any\.whl$", w.name) for w in wheels), (
        "gsplat must be pure Python"
    )
    assert sum(w.stat().st_size for w in wheels) < 20 * 2**20
    versions = {(_name(w.name.split("-")[0]), w.name.split("-")[1]) for w in wheels}
    assert len(versions) == len(names), f"one version per package: {sorted(versions)}"
    ignored = subprocess.run(
        ["git", "check-ignore", *[str(w.relative_to(ROOT)) for w in wheels]], cwd=ROOT, capture_output=True
    )
    assert ignored.returncode == 1, f"git ignores: {ignored.stdout.decode()}"
    for wheel in wheels:
        missing = _requirements(wheel) - names - PROVIDED
        assert not missing, f"{wheel.name} needs {sorted(missing)}, which gpu_wheels/ does not hold"


def test_benchmark_quick_reports_every_figure(tmp_path):
    path = tmp_path / "bench.json"
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_gpu_mapping.py"), "--quick", "--json", str(path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    report = json.loads(path.read_text())
    assert report["target_seconds_per_viewpoint"] == 0.5 and report["quick"] is True
    for key in ("torch", "torch_cuda", "cuda_available", "gsplat", "cpu_count"):
        assert key in report["machine"]
    cpu = report["cpu"]
    assert cpu["backend"] == "cpu" and (cpu["width"], cpu["height"]) == (32, 24)
    assert cpu["viewpoints"] == 2 == len(cpu["seconds_per_viewpoint"]) == len(cpu["gaussians"])
    assert cpu["iterations_timed"] == 2 * 3
    assert 0 < cpu["median_iteration_seconds"] < cpu["median_seconds_per_viewpoint"]
    assert cpu["gaussians"][-1] > 0
    gpu = report["gpu"]
    if torch.cuda.is_available() and report["machine"]["gsplat"]:
        assert gpu["backend"] == "gsplat" and gpu["viewpoints"] == 2
        assert report["gpu_ratio_vs_target"] == gpu["median_seconds_per_viewpoint"] / 0.5
    else:
        assert "gpu_ratio_vs_target" not in report
        assert gpu == {"skipped": "no CUDA device (torch.cuda.is_available() is False)"} or (
            "gsplat" in gpu["skipped"]
        )
    lines = out.stdout.splitlines()
    assert any(line.startswith("gpu: ") for line in lines) and any(
        line.startswith("cpu: 32x24 cpu") for line in lines
    )
