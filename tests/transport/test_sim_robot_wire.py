"""The smoke mission over real Zenoh sessions on loopback: ``octosplat sim-robot`` serves the
simulated greenhouse as a robot, ``octosplat run configs/smoke_wire.yaml`` maps it through the
``live`` scene and the ``transport`` executor, each in its own process.

The live run has no ground truth, so its map is compared with the in-process smoke run of the
same seed by what it produced: the Gaussians PLY count (within 1%), the fruit count, and the F1 of
its fruit points, which this test computes against the ground truth of the scene that
configs/smoke.yaml builds (the evaluation's own function and threshold).
"""

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from octosplat.config import load_config

zenoh = pytest.importorskip("zenoh")

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
WIRE = ROOT / "configs" / "smoke_wire.yaml"
DEADLINE_S = 420  # the whole exchange; both processes are killed beyond it


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_is_free(port: int) -> bool:
    """Nothing listens on ``port`` any more (connections left in TIME_WAIT do not count)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
    return True


class _Lines:
    """Collects a process's stdout lines on a thread; :meth:`wait_for` blocks until one matches."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True


class _Products:
    """A client session on the robot's router subscribed to the mapper's products."""

    KEYS = {
        "fruits": "octosplat/fruits",
        "fruit_points": "octosplat/fruit_points",
        "status": "octosplat/status",
    }

    def __init__(self, endpoint: str) -> None:
        zc = zenoh.Config()
        zc.insert_json5("mode", '"client"')
        zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
        zc.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(zc)
        self.got: dict[str, list[bytes]] = {k: [] for k in self.KEYS}
        self._subs = [
            self.session.declare_subscriber(key, self._handler(name)) for name, key in self.KEYS.items()
        ]

    def _handler(self, name: str):
        def on_sample(sample) -> None:
            self.got[name].append(sample.payload.to_bytes())

        return on_sample

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def wire_run(tmp_path_factory):
    """The smoke mission over the wire, then the in-process smoke run of the same seed."""
    from octosplat.pipeline.run import run

    tmp = tmp_path_factory.mktemp("wire")
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    t0 = time.monotonic()
    robot = subprocess.Popen(
        [sys.executable, "-m", "octosplat", "sim-robot", str(SMOKE), "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    mapper = None
    products = None
    try:
        robot_out = _Lines(robot)
        assert robot_out.wait_for("sim-robot ready", 180), robot_out.lines
        products = _Products(endpoint)
        mapper = subprocess.run(
            [
                sys.executable,
                "-m",
                "octosplat",
                "run",
                str(WIRE),
                "--out",
                str(tmp / "wire"),
                "--no-progress",
                "--set",
                f'transport.connect=["{endpoint}"]',
            ],
            capture_output=True,
            text=True,
            timeout=DEADLINE_S - (time.monotonic() - t0),
        )
        robot_rc = robot.wait(timeout=max(10.0, DEADLINE_S - (time.monotonic() - t0)))
        robot_err = robot.stderr.read()
    finally:
        if robot.poll() is None:
            robot.kill()
            robot.wait()
        if products is not None:
            products.close()
    wire_s = time.monotonic() - t0
    reference = run(load_config(SMOKE), tmp / "reference", progress=False)
    return {
        "port": port,
        "mapper": mapper,
        "robot_rc": robot_rc,
        "robot_out": robot_out.lines,
        "robot_err": robot_err,
        "out": tmp / "wire",
        "reference": reference,
        "reference_dir": tmp / "reference",
        "products": products.got,
        "wire_s": wire_s,
    }


@pytest.mark.slow
def test_both_processes_finish_and_release_the_port(wire_run):
    mapper = wire_run["mapper"]
    assert mapper.returncode == 0, mapper.stderr[-3000:]
    assert "run folder:" in mapper.stdout
    assert wire_run["robot_rc"] == 0, wire_run["robot_err"][-3000:]
    assert any("4 frame(s) published, 0 message(s) refused" in line for line in wire_run["robot_out"])
    assert _port_is_free(wire_run["port"])
    assert wire_run["wire_s"] < DEADLINE_S


@pytest.mark.slow
def test_the_wire_map_matches_the_in_process_run(wire_run):
    from octosplat.eval.geometry import reconstruction_metrics
    from octosplat.plugins import get_registry
    from octosplat.splat.export import read_gaussian_ply, read_point_cloud_ply

    assert wire_run["mapper"].returncode == 0, wire_run["mapper"].stderr[-3000:]
    out, ref = wire_run["out"], wire_run["reference"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["viewpoints"] == ref["viewpoints"] == 4
    assert m["failed_motions"] == 0 and m["rejected_frames"] == 0
    assert m["f1"] is None  # the live scene has no ground truth
    # every frame crossed complete; none dropped or rejected on the way
    assert m["transport"]["frames"] == 4
    assert m["transport"]["frames_dropped"] == 0 and m["transport"]["rejected"] == 0

    n_wire = len(read_gaussian_ply(out / "gaussians.ply").means)
    assert n_wire == m["num_gaussians"]
    assert abs(n_wire - ref["num_gaussians"]) <= 0.01 * ref["num_gaussians"]
    assert m["fruit_count"] == ref["fruit_count"]

    cfg = load_config(SMOKE)
    scene = get_registry().build("scene", cfg.scene)
    truth = np.asarray(scene.ground_truth().points)
    points = read_point_cloud_ply(out / "fruit_points.ply")[0]
    f1 = reconstruction_metrics(points, truth, cfg.eval.threshold).f1
    assert f1 == pytest.approx(ref["f1"], abs=0.01)


@pytest.mark.slow
def test_the_mapper_publishes_its_products_back(wire_run):
    from octosplat.splat.export import read_point_cloud_ply
    from octosplat.transport.products import decode_point_cloud2, decode_string

    assert wire_run["mapper"].returncode == 0, wire_run["mapper"].stderr[-3000:]
    got = wire_run["products"]
    out = wire_run["out"]
    m = json.loads((out / "metrics.json").read_text())
    statuses = [json.loads(decode_string(raw)) for raw in got["status"]]
    assert [s["state"] for s in statuses] == ["moving"] * 4 + ["done"]
    assert statuses[-1]["viewpoints"] == 4 and statuses[-1]["fruit_count"] == m["fruit_count"]

    assert len(got["fruits"]) == 1
    table = json.loads(decode_string(got["fruits"][0]))
    assert table["count"] == m["fruit_count"] == len(table["fruits"])
    csv_rows = (out / "fruits.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + table["count"]

    assert len(got["fruit_points"]) == 1
    cloud = decode_point_cloud2(got["fruit_points"][0])
    ply = read_point_cloud_ply(out / "fruit_points.ply")[0]
    assert cloud.shape == ply.shape and len(cloud) > 0
    np.testing.assert_allclose(cloud, ply, atol=1e-6)
