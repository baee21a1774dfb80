#!/usr/bin/env bash
# GPU check: the CUDA tests and the GPU mapping benchmark on a machine with an NVIDIA GPU, a CUDA
# build of torch and no network. Needs only this repository (gsplat and the small pure-Python
# packages the splat modules import travel as wheels in gpu_wheels/; no Open3D, no simulator).
#   1. env:     picks a Python whose torch sees CUDA, installs gpu_wheels/ and this repository's
#               core and bundled plugins (no dependencies, no index) into a scratch folder put on
#               PYTHONPATH, and records the Python, torch, CUDA, nvcc and GPU versions;
#   2. build:   gsplat's first-use CUDA compile (TORCH_CUDA_ARCH_LIST = the detected GPU only,
#               MAX_JOBS = nproc) beside the compiled CPU kernels the tests compare against;
#   3. tests:   tests/splat/test_rasterizer_gsplat.py and every other test file named *cuda* or
#               *gsplat* (or marked cuda) under tests/ and plugins/*/tests; a module that cannot
#               be imported here is reported and the others still run;
#               (among them the 3D rasterizer's and the surfel rasterizer's CPU/CUDA agreement);
#   4. bench:   benchmarks/bench_gpu_mapping.py (SGS on the GPU at 640x480, then surfel2d, beside
#               the CPU kernel at 320x240);
#   5. summary: $OUT/gpu_check.json with every figure and step status.
# Every step runs under `timeout`, sized from a total budget, so a slow step still leaves the
# others' results. Writes to $OUT: gpu_check.json and one log per step (env, build, tests, bench).
# Usage: OUT=/some/folder bash scripts/gpu_check.sh
# Environment: OUT (default ./out/gpu_check), GPU_CHECK_BUDGET (seconds for everything, default
# 450), GPU_CHECK_WORK (scratch folder, default /tmp/octosplat_gpu_check), GPU_CHECK_QUICK=1
# (tiny benchmark sizes), PYTHON (interpreter to try first).
set -uo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
OUT=${OUT:-$REPO/out/gpu_check}
WORK=${GPU_CHECK_WORK:-/tmp/octosplat_gpu_check}
BUDGET=${GPU_CHECK_BUDGET:-450}
QUICK=${GPU_CHECK_QUICK:-0}
SITE=$WORK/site
mkdir -p "$OUT" "$WORK"
rm -f "$WORK"/steps.tsv "$WORK"/*.json "$WORK"/*.xml "$WORK"/pythonpath "$WORK"/gsplat_built
export PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
export OCTOSPLAT_CACHE=${OCTOSPLAT_CACHE:-$WORK/cache} TORCH_EXTENSIONS_DIR=${TORCH_EXTENSIONS_DIR:-$WORK/torch_extensions}
T0=$SECONDS

say() { printf '[gpu_check %3ds] %s\n' $((SECONDS - T0)) "$*"; }
# seconds a step may take: at most $1, leaving $2 (scaled to a budget other than 450) for the
# steps after it
allow() {
  local left=$((BUDGET - (SECONDS - T0) - $2 * BUDGET / 450))
  ((left < $1)) && echo $((left > 5 ? left : 5)) || echo "$1"
}
# run_step NAME SECONDS COMMAND...: log to $OUT/NAME.log (appended), status to steps.tsv
run_step() {
  local name=$1 limit=$2 t=$SECONDS rc
  shift 2
  say "$name: up to ${limit}s"
  timeout --kill-after=10 "$limit" "$@" >>"$OUT/$name.log" 2>&1
  rc=$?
  printf '%s\t%s\t%s\t%s\n' "$name" "$rc" $((SECONDS - t)) "$limit" >>"$WORK/steps.tsv"
  say "$name: exit $rc after $((SECONDS - t))s$([ "$rc" -eq 124 ] || [ "$rc" -eq 137 ] && echo ' (timed out)')"
  return "$rc"
}
: >"$OUT/env.log"; : >"$OUT/build.log"; : >"$OUT/tests.log"; : >"$OUT/bench.log"

# -- 1. env: interpreter, wheels, this repository -----------------------------------------
PY=""
for cand in ${PYTHON:-} python3 python /opt/torch/.venv/bin/python3; do
  command -v "$cand" >/dev/null 2>&1 || continue
  if "$cand" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' >/dev/null 2>&1; then
    PY=$cand; break
  fi
  [ -z "$PY" ] && "$cand" -c 'import torch' >/dev/null 2>&1 && PY_NO_CUDA=$cand
done
if [ -z "$PY" ]; then
  PY=${PY_NO_CUDA:-python3}
  say "no Python here has a torch that sees CUDA; running the CPU parts with $PY" | tee -a "$OUT/env.log"
fi
say "python: $(command -v "$PY")" | tee -a "$OUT/env.log"
# The machine's Python may itself be a virtual environment (whose packages a nested venv would
# not see), so everything goes into one folder on PYTHONPATH instead of a venv. The core is
# imported from the source tree in every step (the tests import it from there too), so its
# compiled kernels are built once; the installed copy contributes the entry points.
export PYTHONPATH=$REPO:$SITE${PYTHONPATH:+:$PYTHONPATH}
export PATH=$PATH:$WORK/ninja/bin  # the wheel's ninja, where the machine has none

install_env() {
  set -x
  rm -rf "$SITE"
  local names
  names=$(ls gpu_wheels/*.whl | xargs -n1 basename | cut -d- -f1 | grep -v -x ninja | sort -u)
  # ninja (a binary in the wheel's scripts) in a folder of its own: a later --upgrade into
  # $SITE replaces $SITE/bin
  rm -rf "$WORK/ninja"
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --disable-pip-version-check \
    --find-links gpu_wheels --target "$WORK/ninja" ninja || echo "wheel ninja: not installable here"
  # by name, so pip picks the wheel built for this Python; one by one if any has none
  # shellcheck disable=SC2086
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --disable-pip-version-check \
    --find-links gpu_wheels --target "$SITE" $names || for n in $names; do
    "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --disable-pip-version-check \
      --find-links gpu_wheels --target "$SITE" --upgrade "$n" || echo "wheel $n: not installable here"
  done
  # the core and the bundled plugins, with their entry points, without their dependencies
  "$PY" -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --no-cache-dir \
    --disable-pip-version-check --target "$SITE" --upgrade . plugins/*/ || {
    echo "pip could not build this repository here; using the source tree with written entry points"
    "$PY" - "$SITE" <<'PYEOF'
import pathlib, sys, tomllib
site = pathlib.Path(sys.argv[1]); site.mkdir(parents=True, exist_ok=True)
roots = [pathlib.Path(".")] + sorted(p.parent for p in pathlib.Path("plugins").glob("*/pyproject.toml"))
for root in roots:
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    info = site / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    groups = project.get("entry-points", {})
    (info / "entry_points.txt").write_text("".join(
        f"[{g}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) for g, eps in groups.items()))
PYEOF
    export PYTHONPATH=$REPO:$(ls -d "$REPO"/plugins/*/ | tr '\n' ':')$PYTHONPATH
    echo "PYTHONPATH=$PYTHONPATH" >"$WORK/pythonpath"
  }
  set +x
}
export REPO WORK SITE PY OUT
export -f install_env
run_step env "$(allow 120 330)" bash -c install_env
[ -f "$WORK/pythonpath" ] && export "$(cat "$WORK/pythonpath")"
{
  echo "== nvidia-smi"; nvidia-smi 2>&1 | head -20
  echo "== nvcc"; nvcc --version 2>&1 | tail -2
  echo "== g++"; g++ --version 2>&1 | head -1
  echo "== ninja"; command -v ninja; ninja --version 2>&1
} >>"$OUT/env.log" 2>&1
"$PY" - "$WORK/env.json" >>"$OUT/env.log" 2>&1 <<'PYEOF'
import json, os, platform, shutil, subprocess, sys
info = {"python": sys.executable, "python_version": platform.python_version(), "nproc": os.cpu_count()}
try:
    import torch
    info.update(torch=torch.__version__, torch_cuda=torch.version.cuda, cuda_available=torch.cuda.is_available())
    if torch.cuda.is_available():
        p = torch.cuda.get_device_properties(0)
        info.update(gpu_name=p.name, gpu_capability=f"{p.major}.{p.minor}", gpu_memory_gb=round(p.total_memory / 2**30, 1),
                    gpu_multiprocessors=p.multi_processor_count)
except Exception as e:
    info["torch_error"] = repr(e)
info["ninja_binary"] = shutil.which("ninja")
for mod in ("gsplat", "octosplat", "octosplat_sgs", "pydantic", "jaxtyping", "pluggy", "numpy"):
    try:
        m = __import__(mod)
        info[f"{mod}_version"] = getattr(m, "__version__", "?")
        info[f"{mod}_path"] = os.path.dirname(getattr(m, "__file__", "") or "")
    except Exception as e:
        info[f"{mod}_error"] = f"{type(e).__name__}: {e}"
if shutil.which("nvcc"):
    info["nvcc"] = subprocess.run(["nvcc", "--version"], capture_output=True, text=True).stdout.strip().splitlines()[-1]
if shutil.which("nvidia-smi"):
    q = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv,noheader"],
                       capture_output=True, text=True).stdout.strip()
    info["nvidia_smi"] = q
print(json.dumps(info, indent=1))
json.dump(info, open(sys.argv[1], "w"), indent=1)
PYEOF
CAP=$("$PY" -c 'import json,sys; print(json.load(open(sys.argv[1])).get("gpu_capability", ""))' "$WORK/env.json" 2>/dev/null)
if [ -n "$CAP" ]; then export TORCH_CUDA_ARCH_LIST=$CAP; fi
export MAX_JOBS=$(nproc)
say "GPU capability '${CAP:-none}', TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-unset}, MAX_JOBS=$MAX_JOBS"

# -- 2. build: gsplat's CUDA extension beside the CPU kernels -------------------------------
build_cpu() {
  "$PY" -c '
import time; t = time.time()
from octosplat.splat.rasterizer import cpu; cpu.kernel()
from octosplat.splat import losses; losses.build_ssim_kernel()
try:  # the surfel kernel the surfel2d gsplat tests compare against
    from octosplat_surfel2d.rasterizer import cpu as surfel_cpu; surfel_cpu.kernel()
except Exception as e:
    print(f"surfel CPU kernel not built: {type(e).__name__}: {e}")
print(f"CPU kernels built in {time.time() - t:.1f} s")'
}
build_gsplat() {
  "$PY" -c '
import os, time; t = time.time()
import torch
from gsplat.cuda._backend import _C
assert _C is not None, "gsplat found no CUDA toolkit"
print(f"gsplat CUDA extension ready in {time.time() - t:.1f} s")
open(os.path.join(os.environ["WORK"], "gsplat_built"), "w").write(f"{time.time() - t:.1f}")
from octosplat.splat.rasterizer import rasterize
from octosplat.splat.rasterizer.testing import random_scene
scene = random_scene(100, 3, 32, 24, seed=0, dtype=torch.float32)
out = rasterize(**{k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}, backend="gsplat")
torch.cuda.synchronize(); print("gsplat render ok:", tuple(out.features.shape), out.meta["backend"])'
}
export -f build_cpu build_gsplat
GSPLAT_OK=0
if [ -n "$CAP" ]; then
  LIMIT=$(allow 330 120)
  ( run_step build_cpu "$LIMIT" bash -c build_cpu ) &
  CPU_PID=$!
  run_step build_gsplat "$LIMIT" bash -c build_gsplat
  wait "$CPU_PID"
  [ -f "$WORK/gsplat_built" ] && GSPLAT_OK=1  # built, even if its first render failed
else
  echo "no CUDA device: gsplat is not built" >>"$OUT/build.log"
  run_step build_cpu "$(allow 240 120)" bash -c build_cpu
fi
cat "$OUT/build_cpu.log" "$OUT/build_gsplat.log" >>"$OUT/build.log" 2>/dev/null
rm -f "$OUT/build_cpu.log" "$OUT/build_gsplat.log"

# -- 3. tests -------------------------------------------------------------------------------
mapfile -t BY_NAME < <(ls tests/splat/test_rasterizer_gsplat.py \
  $(find tests plugins/*/tests -name 'test_*.py' \( -name '*cuda*' -o -name '*gsplat*' \) 2>/dev/null) | sort -u)
mapfile -t BY_MARK < <(grep -lE 'pytest\.mark\.cuda' /dev/null $(find tests plugins/*/tests -name 'test_*.py' 2>/dev/null) \
  | grep -v -x -F -f <(printf '%s\n' "${BY_NAME[@]}") | sort -u)
echo "test files (whole): ${BY_NAME[*]}" >>"$OUT/tests.log"
echo "test files (-m cuda): ${BY_MARK[*]:-none}" >>"$OUT/tests.log"
PYTEST=("$PY" -m pytest -q -rA -p no:cacheprovider --continue-on-collection-errors -o addopts="" -p no:dash)
if [ -n "$CAP" ] && [ "$GSPLAT_OK" -eq 0 ]; then
  echo "gsplat did not build (see build.log): the gsplat tests would rebuild it, so they are not run" >>"$OUT/tests.log"
  printf 'tests\tnot run\t0\t0\n' >>"$WORK/steps.tsv"
else
  run_step tests "$(allow 150 100)" "${PYTEST[@]}" --junitxml="$WORK/junit_name.xml" "${BY_NAME[@]}"
  if [ ${#BY_MARK[@]} -gt 0 ]; then
    run_step tests "$(allow 90 100)" "${PYTEST[@]}" -m cuda --junitxml="$WORK/junit_mark.xml" "${BY_MARK[@]}"
  fi
fi

# -- 4. benchmark ---------------------------------------------------------------------------
BENCH=("$PY" benchmarks/bench_gpu_mapping.py --json "$WORK/bench.json")
[ "$QUICK" = 1 ] && BENCH+=(--quick)
[ -n "$CAP" ] && [ "$GSPLAT_OK" -eq 0 ] && BENCH+=(--skip-gpu "gsplat did not build (see build.log)")
LIMIT=$(allow 400 15)
run_step bench "$LIMIT" "${BENCH[@]}" --time-budget $((LIMIT > 40 ? LIMIT - 25 : LIMIT * 2 / 3))

# -- 5. summary -----------------------------------------------------------------------------
"$PY" - "$WORK" "$OUT/gpu_check.json" $((SECONDS - T0)) "$BUDGET" <<'PYEOF'
import glob, json, os, sys, xml.etree.ElementTree as ET
work, out, wall, budget = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
def load(name):
    try:
        return json.load(open(os.path.join(work, name)))
    except Exception as e:
        return {"missing": f"{name}: {type(e).__name__}: {e}"}
steps = []
for line in open(os.path.join(work, "steps.tsv")) if os.path.exists(os.path.join(work, "steps.tsv")) else []:
    name, rc, secs, limit = line.rstrip("\n").split("\t")
    steps.append({"step": name, "exit": rc, "seconds": int(secs), "limit_seconds": int(limit),
                  "timed_out": rc in ("124", "137")})
tests = {"passed": 0, "failed": 0, "errors": 0, "skipped": 0, "failures": [], "skip_reasons": [], "files": []}
for path in sorted(glob.glob(os.path.join(work, "junit_*.xml"))):
    for case in ET.parse(path).getroot().iter("testcase"):
        name = f"{case.get('classname')}::{case.get('name')}"
        kids = {c.tag: c for c in case}
        if "failure" in kids:
            tests["failed"] += 1; tests["failures"].append(name + ": " + (kids["failure"].get("message") or "")[:300])
        elif "error" in kids:
            tests["errors"] += 1; tests["failures"].append(name + ": " + (kids["error"].get("message") or "")[:300])
        elif "skipped" in kids:
            tests["skipped"] += 1; tests["skip_reasons"].append(name + ": " + (kids["skipped"].get("message") or ""))
        else:
            tests["passed"] += 1
    tests["files"].append(os.path.basename(path))
if not tests["files"]:
    tests["not_run"] = "no test report (see tests.log)"
env, bench = load("env.json"), load("bench.json")
mark = os.path.join(work, "gsplat_built")
compile_s = float(open(mark).read() or "nan") if os.path.exists(mark) else None
gpu = bench.get("gpu", {}) if isinstance(bench, dict) else {}
report = {
    "wall_seconds": wall, "budget_seconds": budget,
    "gpu_name": env.get("gpu_name"), "torch": env.get("torch"), "torch_cuda": env.get("torch_cuda"),
    "gsplat": env.get("gsplat_version"), "nvcc": env.get("nvcc"),
    "gsplat_built": compile_s is not None, "gsplat_build_seconds": compile_s,
    "torch_cuda_arch_list": os.environ.get("TORCH_CUDA_ARCH_LIST"), "max_jobs": os.environ.get("MAX_JOBS"),
    "steps": steps, "tests": tests,
    "gpu_seconds_per_viewpoint": gpu.get("median_seconds_per_viewpoint"),
    "gpu_iteration_seconds": gpu.get("median_iteration_seconds"),
    "cpu_seconds_per_viewpoint": bench.get("cpu", {}).get("median_seconds_per_viewpoint"),
    "cpu_iteration_seconds": bench.get("cpu", {}).get("median_iteration_seconds"),
    "gpu_ratio_vs_target": bench.get("gpu_ratio_vs_target"),
    "gpu_surfel2d_seconds_per_viewpoint": bench.get("gpu_surfel2d", {}).get("median_seconds_per_viewpoint"),
    "gpu_surfel2d_iteration_seconds": bench.get("gpu_surfel2d", {}).get("median_iteration_seconds"),
    "target_seconds_per_viewpoint": bench.get("target_seconds_per_viewpoint"),
    "env": env, "benchmark": bench,
}
json.dump(report, open(out, "w"), indent=1)
print(json.dumps({k: v for k, v in report.items() if k not in ("env", "benchmark", "steps")}, indent=1))
PYEOF
say "done: $OUT/gpu_check.json"
