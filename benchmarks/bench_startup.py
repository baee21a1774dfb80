"""Start-up benchmark: wall time of fresh ``octosplat`` processes against the 1 s target.

Run: ``python benchmarks/bench_startup.py [--repeats 5]``.

Each case starts a new interpreter (no warm process, so every import counts): the console
script's ``octosplat --help`` and ``octosplat plugins``, and ``python -c "import octosplat"``.
One unmeasured run first fills the file-system cache and writes the bytecode; then the median
of ``--repeats`` runs is printed with its ratio to the target (below 1: met), and which heavy
libraries (torch, open3d, scikit-learn) the same command imported. The load average is printed
too: on a shared machine the times include waiting for a core.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

TARGET_S = 1.0
HEAVY = ("torch", "open3d", "sklearn")

REPORT = f"print('\\nHEAVY ' + json.dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
# Runs the CLI in-process with the given arguments, then prints the heavy modules it imported.
CLI_PROBE = (
    "import json, sys\nfrom octosplat.cli import main\n"
    "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n" + REPORT
)
IMPORT_PROBE = "import json, sys\nimport octosplat\n" + REPORT


def console_script() -> list[str]:
    """The ``octosplat`` console script beside this interpreter (else ``python -m octosplat``)."""
    script = Path(sys.executable).with_name("octosplat")
    if script.exists():
        return [str(script)]
    found = shutil.which("octosplat")
    return [found] if found else [sys.executable, "-m", "octosplat"]


def cases() -> dict[str, tuple[list[str], list[str] | None]]:
    """Case name -> (command to time, its CLI arguments for the import probe; None: no CLI)."""
    cli = console_script()
    return {
        "octosplat --help": ([*cli, "--help"], ["--help"]),
        "octosplat plugins": ([*cli, "plugins"], ["plugins"]),
        'python -c "import octosplat"': ([sys.executable, "-c", "import octosplat"], None),
    }


def _env() -> dict[str, str]:
    env = dict(os.environ)
    for var in ("OCTOSPLAT_PLUGINS", "OCTOSPLAT_DISABLE_PLUGINS"):
        env.pop(var, None)
    return env


def time_once(cmd: list[str]) -> float:
    """Seconds of wall time from starting ``cmd`` to its exit (output discarded)."""
    t0 = time.perf_counter()
    subprocess.run(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def heavy_imports(cli_args: list[str] | None) -> str:
    """The heavy libraries imported by the CLI with ``cli_args`` (None: by ``import octosplat``)."""
    if cli_args is None:
        cmd = [sys.executable, "-c", IMPORT_PROBE]
    else:
        cmd = [sys.executable, "-c", CLI_PROBE, *cli_args]
    out = subprocess.run(cmd, env=_env(), capture_output=True, text=True, check=True).stdout
    names = json.loads(out.rpartition("\nHEAVY ")[2])
    return ", ".join(names) or "-"


def main(argv: list[str] | None = None) -> int:
    """Time every case and print medians, ratios to the target and heavy imports."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="fresh processes per case (default 5)")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load average {load:.2f}")
    print(f"{'case':32s} {'median s':>9s} {'min s':>7s} {'/ 1 s':>7s}  heavy imports")
    worst = 0.0
    for name, (cmd, probe) in cases().items():
        time_once(cmd)  # file-system cache and bytecode
        times = [time_once(cmd) for _ in range(args.repeats)]
        med = statistics.median(times)
        worst = max(worst, med)
        print(f"{name:32s} {med:9.3f} {min(times):7.3f} {med / TARGET_S:7.2f}  {heavy_imports(probe)}")
    print(f"target: every case under {TARGET_S:.0f} s: {'met' if worst < TARGET_S else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
