"""Runs the bench's experiments: one at a time, in N local processes, or as tasks on a Ray cluster.

Every executor runs a replay only once its own scene's recording has finished, skips experiments
whose run folder already holds ``metrics.json`` (an interrupted bench resumes), retries a failed
experiment once and then reports it, and hands the results back in the plan's order. What the
experiments are, and what is done with their metrics, is :mod:`octosplat.pipeline.bench`'s job.

Executors:

* ``serial`` with ``workers=1``: the plan's order, one experiment after the other.
* ``serial`` with ``workers=N``: N experiments at once on this machine (each is a subprocess).
* ``ray``: each experiment a Ray task (``pip install 'octosplat[cluster]'``). No shared
  filesystem is needed: the driver sends a task its config files (the ``extends`` chain) and, for
  a replay, its recording; the task runs the experiment in a temporary folder on its node and
  returns the run folder's files (and a recording's bag), which the driver writes into the bench
  folder. Every node needs the same octosplat installation as the driver.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from octosplat.io.atomic import write_bytes
from octosplat.pipeline.bench import Experiment

log = logging.getLogger(__name__)

EXECUTORS = ("serial", "ray")
ATTEMPTS = 2
"""Tries per experiment: the first run and one retry."""


@dataclass
class Outcome:
    """What one try of an experiment gave: its metrics, or why there are none."""

    metrics: dict | None = None
    error: str | None = None


@dataclass
class PlanResult:
    """The bench's experiments after a run.

    Attributes:
        finished: (experiment, metrics) of each experiment with metrics, in the plan's order.
        failed: one entry per experiment without metrics, in the plan's order: ``experiment``,
            ``condition``, ``row``, ``replica`` and ``error`` (the last try's).
    """

    finished: list[tuple[Experiment, dict]] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)


def run_experiment(exp: Experiment, root: Path, configs: Path, timeout: float | None) -> Outcome:
    """Run one experiment as a subprocess into ``exp.folder(root)``, or reuse its finished folder.

    Args:
        exp: the experiment.
        root: the bench folder.
        configs: the folder holding ``exp.config``.
        timeout: seconds allowed, or None.
    """
    folder = exp.folder(root)
    metrics_file = folder / "metrics.json"
    if metrics_file.exists():
        return Outcome(json.loads(metrics_file.read_text()))
    if folder.exists():  # an interrupted experiment: start it over
        shutil.rmtree(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    bag = exp.bag(root)
    sets = [a for o in exp.overrides for a in ("--set", o)]
    cli = [sys.executable, "-m", "octosplat.cli"]
    if exp.kind == "run":
        cmd = cli + ["run", str(configs / exp.config), "--out", str(folder), "--no-progress"] + sets
        if exp.record:
            if bag.exists():
                shutil.rmtree(bag)
            cmd += ["--record", str(bag)]
    else:
        if not bag.exists():
            return Outcome(error=f"no recording to replay at {bag}")
        cmd = cli + ["replay", str(bag), "--config", str(configs / exp.config), "--out", str(folder)] + sets
    log.info("bench: %s %s row %d rep %d", exp.name, exp.condition, *exp.scene)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return Outcome(error=f"timed out after {timeout} s")
    if r.returncode != 0 or not metrics_file.exists():
        tail = (r.stderr or r.stdout).strip().splitlines()[-5:]
        return Outcome(error=f"exit {r.returncode}: " + " | ".join(tail))
    return Outcome(json.loads(metrics_file.read_text()))


def run_plan(
    plan: list[Experiment],
    root: Path,
    configs: Path,
    timeout: float | None = None,
    executor: str = "serial",
    workers: int = 1,
    address: str | None = None,
) -> PlanResult:
    """Run (or reuse) every experiment of ``plan``; returns them in the plan's order.

    Args:
        plan: the experiments, recordings before their replays.
        root: the bench folder.
        configs: the folder with the experiments' config files.
        timeout: seconds allowed per try of an experiment.
        executor: ``serial`` (this machine) or ``ray``.
        workers: experiments at once on this machine (``serial`` only).
        address: the Ray cluster (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``); None joins
            ``RAY_ADDRESS`` or a cluster ``ray start`` began on this machine, else starts a
            local Ray instance (a Ray connection this process has already is used as it is).

    Raises:
        ValidationError: naming ``--executor``, ``--workers`` or ``--address`` for a bad value.
        OctoSplatError: ``--executor ray`` without Ray installed.
    """
    check_executor(executor, workers, address)
    if executor == "ray":
        runner: _Runner = _RayRunner(root, configs, timeout, address)
    elif workers > 1:
        runner = _PoolRunner(root, configs, timeout, workers)
    else:
        runner = _SerialRunner(root, configs, timeout)
    try:
        outcomes = _Scheduler(plan, root, runner).run()
    finally:
        runner.close()
    out = PlanResult()
    for i, exp in enumerate(plan):
        o = outcomes[i]
        if o.metrics is not None:
            out.finished.append((exp, o.metrics))
        else:
            out.failed.append(
                {
                    "experiment": exp.name,
                    "condition": exp.condition,
                    "row": exp.scene[0],
                    "replica": exp.scene[1],
                    "error": o.error,
                }
            )
    return out


def check_executor(executor: str, workers: int, address: str | None) -> None:
    """Reject executor settings that do not fit together (see :func:`run_plan`)."""
    from octosplat.core.errors import ValidationError

    if executor not in EXECUTORS:
        raise ValidationError("--executor", executor, " or ".join(EXECUTORS))
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValidationError("--workers", workers, "an integer >= 1")
    if executor == "ray" and workers != 1:
        raise ValidationError("--workers", workers, "1 with --executor ray (Ray schedules by CPUs)")
    if executor != "ray" and address is not None:
        raise ValidationError("--address", address, "only with --executor ray")


class _Scheduler:
    """Starts each experiment once it may run, retries a failure once, collects outcomes."""

    def __init__(self, plan: list[Experiment], root: Path, runner: _Runner) -> None:
        self.plan, self.root, self.runner = plan, root, runner
        self.recording = {exp.bag(root): i for i, exp in enumerate(plan) if exp.record}
        self.waiting: dict[int, list[int]] = {}  # recording index -> replays waiting for it
        self.outcomes: dict[int, Outcome] = {}
        self.tries: Counter[int] = Counter()
        self.pending: dict[Future, int] = {}

    def run(self) -> dict[int, Outcome]:
        for i, exp in enumerate(self.plan):
            metrics_file = exp.folder(self.root) / "metrics.json"
            rec = self._recording_of(i)
            if metrics_file.exists():  # finished before: reused as it is
                self._finish(i, Outcome(json.loads(metrics_file.read_text())))
            elif rec is not None and rec not in self.outcomes:
                self.waiting.setdefault(rec, []).append(i)
            else:
                self._start(i)
            self._collect(block=False)
        while self.pending:
            self._collect(block=True)
        return self.outcomes

    def _recording_of(self, i: int) -> int | None:
        """The plan index of the recording experiment ``i`` replays (None: none in the plan)."""
        exp = self.plan[i]
        return self.recording.get(exp.bag(self.root)) if exp.kind == "replay" else None

    def _start(self, i: int) -> None:
        exp = self.plan[i]
        rec = self._recording_of(i)
        if rec is not None and self.outcomes[rec].metrics is None:
            log.warning("%s skipped: its recording failed", _label(exp))
            self._finish(i, Outcome(error=f"its recording ({self.plan[rec].key}) failed"))
            return
        self.tries[i] += 1
        self.pending[self.runner.submit(exp)] = i

    def _collect(self, block: bool) -> None:
        """Handle every finished try; with ``block``, first wait for one to finish."""
        while self.pending:
            done, _ = wait(list(self.pending), timeout=None if block else 0, return_when=FIRST_COMPLETED)
            if not done:
                return
            block = False
            self._handle([f for f in self.pending if f in done])

    def _handle(self, done: list[Future]) -> None:
        for fut in done:
            i = self.pending.pop(fut)
            exp = self.plan[i]
            try:
                outcome = self.runner.result(exp, fut)
            except Exception as e:  # a task that raised (a lost node, a worker that died)
                outcome = Outcome(error=f"{type(e).__name__}: {e}")
            if outcome.metrics is None and self.tries[i] < ATTEMPTS:
                log.warning("%s failed (%s); retrying", _label(exp), outcome.error)
                self.tries[i] += 1
                self.pending[self.runner.submit(exp)] = i
                continue
            if outcome.metrics is None:
                log.warning("%s failed: %s", _label(exp), outcome.error)
            self._finish(i, outcome)

    def _finish(self, i: int, outcome: Outcome) -> None:
        self.outcomes[i] = outcome
        for j in self.waiting.pop(i, []):
            self._start(j)


def _label(exp: Experiment) -> str:
    return f"{exp.name} {exp.condition} row {exp.scene[0]} rep {exp.scene[1]}"


class _Runner:
    """Runs one try of an experiment: ``submit`` starts it, ``result`` (on the driver) ends it."""

    def __init__(self, root: Path, configs: Path, timeout: float | None) -> None:
        self.root, self.configs, self.timeout = root, configs, timeout

    def submit(self, exp: Experiment) -> Future:
        raise NotImplementedError

    def result(self, exp: Experiment, fut: Future) -> Outcome:
        return fut.result()

    def close(self) -> None:
        """Release what the runner holds (processes, a Ray connection it opened)."""


class _SerialRunner(_Runner):
    def submit(self, exp: Experiment) -> Future:
        fut: Future = Future()
        fut.set_result(run_experiment(exp, self.root, self.configs, self.timeout))
        return fut


class _PoolRunner(_Runner):
    def __init__(self, root: Path, configs: Path, timeout: float | None, workers: int) -> None:
        super().__init__(root, configs, timeout)
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="bench")

    def submit(self, exp: Experiment) -> Future:
        return self.pool.submit(run_experiment, exp, self.root, self.configs, self.timeout)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def read_tree(path: Path) -> dict[str, bytes]:
    """Every file under ``path``: relative POSIX path -> contents, and each empty folder as
    ``relative/path/`` -> ``b""`` (nothing for a missing folder)."""
    if not path.is_dir():
        return {}
    out = {}
    for p in sorted(path.rglob("*")):
        rel = p.relative_to(path).as_posix()
        if p.is_file():
            out[rel] = p.read_bytes()
        elif p.is_dir() and not any(p.iterdir()):
            out[rel + "/"] = b""
    return out


def write_tree(path: Path, files: dict[str, bytes], last: str | None = None) -> None:
    """Replace the folder ``path`` with ``files`` (:func:`read_tree`'s form); ``last`` is written
    last and atomically, so a folder holding it is complete."""
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    for rel, data in files.items():
        if rel.endswith("/"):
            (path / rel).mkdir(parents=True, exist_ok=True)
        elif rel != last:
            (path / rel).parent.mkdir(parents=True, exist_ok=True)
            (path / rel).write_bytes(data)
    if last is not None and last in files:
        write_bytes(path / last, files[last])


def config_files(path: Path) -> dict[str, bytes]:
    """A config and every file its ``extends`` chain reads: real absolute path -> contents.

    A config that cannot be layered (missing, malformed) is sent as it is, so that the
    experiment reports the problem where it runs.
    """
    from octosplat.config.loader import load_layers
    from octosplat.core.errors import OctoSplatError

    try:
        files = load_layers(path).files
    except (OctoSplatError, OSError, ValueError):
        files = [str(path)] if path.is_file() else []
    out = {}
    for f in files:  # its relative ``extends`` names resolve from the folder it was named in
        folder, name = os.path.split(os.path.abspath(f))
        out[os.path.join(os.path.realpath(folder), name)] = Path(f).read_bytes()
    return out


def _mirror(base: Path, real: str) -> Path:
    """Where the real absolute path ``real`` lives inside the mirror folder ``base``."""
    return base / Path(real).relative_to(Path(real).anchor)


def ray_experiment(
    exp: Experiment,
    configs: dict[str, bytes],
    config_dir: str,
    recording: dict[str, bytes] | None,
    timeout: float | None,
) -> dict[str, Any]:
    """One try of an experiment on a Ray worker, in a temporary folder of its node.

    Args:
        exp: the experiment.
        configs: :func:`config_files` of its config (real driver paths, mirrored here so that
            relative ``extends`` names resolve as on the driver).
        config_dir: the driver's config folder (real path).
        recording: the scene's recording (:func:`read_tree` of its bag) for a replay, else None.
        timeout: seconds allowed.

    Returns:
        ``metrics`` (None on failure), ``error``, ``files`` (the run folder, :func:`read_tree`),
        ``bag`` (a recording's bag, else empty) and ``node`` (the worker's host name).
    """
    import platform

    with tempfile.TemporaryDirectory(prefix="octosplat-bench-") as tmp:
        mirror, root = Path(tmp) / "configs", Path(tmp) / "bench"
        for real, data in configs.items():
            _mirror(mirror, real).parent.mkdir(parents=True, exist_ok=True)
            _mirror(mirror, real).write_bytes(data)
        if recording is not None:
            write_tree(exp.bag(root), recording)
        outcome = run_experiment(exp, root, _mirror(mirror, config_dir), timeout)
        ok = outcome.metrics is not None
        return {
            "metrics": outcome.metrics,
            "error": outcome.error,
            "files": read_tree(exp.folder(root)) if ok else {},
            "bag": read_tree(exp.bag(root)) if ok and exp.record else {},
            "node": platform.node(),
        }


class _RayRunner(_Runner):
    def __init__(self, root: Path, configs: Path, timeout: float | None, address: str | None) -> None:
        super().__init__(root, configs, timeout)
        try:
            import ray
        except ImportError:
            from octosplat.core.errors import OctoSplatError

            raise OctoSplatError(
                "--executor ray needs Ray: pip install 'octosplat[cluster]' (or pip install ray)"
            ) from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            ray.init(address=address)
        self.task = ray.remote(max_retries=0)(ray_experiment)
        self.config_dir = os.path.realpath(configs)
        self.config_refs: dict[str, Any] = {}
        self.bag_refs: dict[Path, Any] = {}

    def submit(self, exp: Experiment) -> Future:
        recording = None
        if exp.kind == "replay":
            bag = exp.bag(self.root)
            if bag not in self.bag_refs:
                if not bag.is_dir():
                    fut: Future = Future()
                    fut.set_result({"metrics": None, "error": f"no recording to replay at {bag}"})
                    return fut
                self.bag_refs[bag] = self.ray.put(read_tree(bag))
            recording = self.bag_refs[bag]
        if exp.config not in self.config_refs:
            self.config_refs[exp.config] = self.ray.put(config_files(self.configs / exp.config))
        log.info("bench: %s (Ray task)", _label(exp))
        ref = self.task.remote(exp, self.config_refs[exp.config], self.config_dir, recording, self.timeout)
        return ref.future()

    def result(self, exp: Experiment, fut: Future) -> Outcome:
        r = fut.result()
        if r["metrics"] is None:
            return Outcome(error=r["error"])
        log.info("bench: %s finished on %s", _label(exp), r.get("node"))
        if exp.record:
            bag = exp.bag(self.root)
            write_tree(bag, r["bag"])
            self.bag_refs[bag] = self.ray.put(r["bag"])
        write_tree(exp.folder(self.root), r["files"], last="metrics.json")
        return Outcome(r["metrics"])

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
