#!/usr/bin/env bash
# Sets up OctoSplat in ./.venv on Debian/Ubuntu (x86_64 or aarch64, Jetson included):
#   1. system libraries: Open3D's (libusb-1.0-0, libgomp1), a C++ compiler and Python headers
#      for the compiled CPU kernels, python3-venv;
#   2. a virtual environment with torch: a CPU build on machines without CUDA (never a multi-GB
#      CUDA download), or the system's CUDA torch (e.g. NVIDIA's Jetson wheels) when present;
#   3. the core distribution and the bundled plugin distributions, installed the way any
#      third-party plugin is (through their entry points);
#   4. the compiled CPU kernels, built once ahead of time.
# Usage: scripts/setup.sh [--dev]   (--dev adds the test and lint tools)
# Environment: PYTHON (interpreter, default python3), OCTOSPLAT_TORCH (torch requirement for a
# CPU machine, default torch==2.13.0), OCTOSPLAT_TORCH_INDEX (an extra pip index for it).
set -euo pipefail
cd "$(dirname "$0")/.."

DEV=0
for arg in "$@"; do
  case "$arg" in
    --dev) DEV=1 ;;
    *) echo "setup.sh: unknown option $arg (use --dev)" >&2; exit 2 ;;
  esac
done
PY=${PYTHON:-python3}
say() { printf '\033[1m[setup]\033[0m %s\n' "$*"; }

# -- 1. system packages -------------------------------------------------------------------
need=()
for pkg in libusb-1.0-0 libgomp1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
command -v g++ >/dev/null 2>&1 || need+=(g++)
if [ "$DEV" -eq 1 ] && [ ! -x /usr/bin/chromium ]; then need+=(chromium); fi  # headless browser: viewer tests
"$PY" -c 'import venv, ensurepip' >/dev/null 2>&1 || need+=(python3-venv)
"$PY" - <<'PYEOF' >/dev/null 2>&1 || need+=(python3-dev)
import os, sysconfig
assert os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h"))
PYEOF
if [ ${#need[@]} -gt 0 ]; then
  say "installing system packages: ${need[*]}"
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; elif command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "setup.sh: please install these Debian packages first: ${need[*]}" >&2; exit 1
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# -- 2. virtual environment and torch -----------------------------------------------------
if [ ! -x .venv/bin/python ]; then
  if "$PY" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' >/dev/null 2>&1; then
    say "using the system's CUDA torch (--system-site-packages)"
    "$PY" -m venv --system-site-packages .venv
  else
    "$PY" -m venv .venv
  fi
fi
VPY=.venv/bin/python
$VPY -m pip install -q --upgrade pip "setuptools>=68" wheel 2>&1 | grep -v "is ignored" || true
if ! $VPY -c 'import torch' >/dev/null 2>&1; then
  TORCH_REQ=${OCTOSPLAT_TORCH:-torch==2.13.0}
  if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
    TORCH_REQ=${OCTOSPLAT_TORCH:-torch>=2.1}
    say "CUDA GPU found: installing $TORCH_REQ"
  else
    say "no CUDA GPU: installing the CPU build $TORCH_REQ"
  fi
  extra=()
  [ -n "${OCTOSPLAT_TORCH_INDEX:-}" ] && extra=(--extra-index-url "$OCTOSPLAT_TORCH_INDEX")
  $VPY -m pip install -q "${extra[@]}" "$TORCH_REQ" 2>&1 | grep -v "is ignored" || true
  $VPY -c 'import torch' || { echo "setup.sh: torch failed to install" >&2; exit 1; }
fi

# -- 3. OctoSplat and its plugins ---------------------------------------------------------
extras=""
[ "$DEV" -eq 1 ] && extras="[dev]"
stamp=.venv/.octosplat-installed
want=$(cat pyproject.toml plugins/*/pyproject.toml | sha256sum | cut -c1-16)$extras
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "installing octosplat$extras and the bundled plugins"
  $VPY -m pip install -q --no-build-isolation -e ".$extras" \
    -e plugins/sgs -e plugins/surfel2d -e plugins/gs3lam -e plugins/segmenters 2>&1 \
    | grep -v -e "is ignored" -e "^$" || true
  $VPY -c 'import octosplat, octosplat_sgs, octosplat_segmenters' || { echo "setup.sh: install failed" >&2; exit 1; }
  echo "$want" > "$stamp"
fi

# -- 4. compiled kernels ------------------------------------------------------------------
say "building the CPU kernels (cached after the first time)"
.venv/bin/octosplat doctor --build
say "ready: .venv/bin/octosplat --help"
