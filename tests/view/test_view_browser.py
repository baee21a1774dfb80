"""The viewer end to end: the smoke run with the viewer live in headless Chromium, the finished
run folder, the ``octosplat view`` command, a missing viser, and a clean shutdown."""

import csv
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from view_browser import CHROMIUM, Browser, dump_dom, free_port, port_is_free

from octosplat.cli import main
from octosplat.config import load_config
from octosplat.pipeline.run import run
from octosplat.splat.export import read_point_cloud_ply
from octosplat.view.observer import ViewerObserver
from octosplat.view.run_folder import load_run

viser = pytest.importorskip("viser")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (scripts/setup.sh --dev)"),
]

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
OVERRIDES = ["mission.viewpoints_per_waypoint=3", "output.report=false", "eval.novel_views=1"]


def _wait(predicate, timeout: float, step: float = 0.25):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return predicate()


def _names(names: list[str], prefix: str) -> list[str]:
    return [n for n in names if n.startswith(prefix)]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The smoke run with the viewer attached and a browser connected from the start."""
    from octosplat.view.server import MapViewer

    out = tmp_path_factory.mktemp("view") / "run"
    port = free_port()
    viewer = MapViewer(port=port)
    browser = Browser(viewer.url)
    # Mapping the smoke mission can take less time than Chromium takes to start on a loaded
    # machine; the run starts once the page is connected, so every viewpoint is drawn to it.
    assert _wait(viewer.clients, 90), "no browser connected to the viewer"
    observer = ViewerObserver(viewer)
    seen = []

    def record(loop, frame, timing):
        observer(loop, frame, timing)
        seen.append(
            SimpleNamespace(
                names=viewer.node_names(),
                clients=len(viewer.clients()),
                snapshot=viewer.snapshot,
                queue=len(loop.state.queue),
            )
        )

    metrics = run(load_config(SMOKE, OVERRIDES), out, progress=False, observers=[record])
    ctx = SimpleNamespace(out=out, port=port, viewer=viewer, browser=browser, seen=seen, metrics=metrics)
    yield ctx
    browser.close()
    viewer.stop()


def test_every_viewpoint_redraws_the_scene_from_the_map_state(live):
    seen = live.seen
    assert len(seen) == live.metrics["viewpoints"] >= 2
    for i, rec in enumerate(seen):
        s, names = rec.snapshot, rec.names
        assert s.viewpoints == i + 1 and len(s.camera_path) == i + 1
        assert "/gaussians/splats" in names and len(s.gaussians) > 0
        assert "/voxels/occupied" in names and len(s.voxel_points) > 0
        assert set(np.unique(s.voxel_labels)) <= {0, 1, 2}
        assert ("/frontiers/centroids" in names) == (len(s.frontiers) > 0)
        assert len(_names(names, "/cameras/frustum/")) == i + 1  # one frustum per mapped camera
        assert ("/cameras/path" in names) == (i >= 1)
        assert len(_names(names, "/candidates/view/")) == len(s.candidates) == len(s.candidate_gains)
        assert len(_names(names, "/plan/next/")) == len(s.plan) == rec.queue
        assert len(_names(names, "/fruits/label_")) == len(s.fruits.ids)
    assert any(len(r.snapshot.candidates) for r in seen)  # the planner's scored candidates
    assert any(len(r.snapshot.fruits.ids) for r in seen)  # fruit clusters with volumes
    with (live.out / "timings.csv").open() as f:
        counts = [int(row["num_gaussians"]) for row in csv.DictReader(f)]
    assert [len(r.snapshot.gaussians) for r in seen] == counts  # the map as it was at each viewpoint


def test_a_browser_connected_and_received_the_scene(live, tmp_path):
    clients = _wait(live.viewer.clients, 60)
    assert clients, "no browser connected to the viewer"
    assert any(r.clients >= 1 for r in live.seen)  # connected while the run was mapping
    client = next(iter(clients.values()))
    assert _wait(lambda: client.camera.update_timestamp > 0, 60), "the page never reported its camera"
    names = live.viewer.node_names()
    assert {"/gaussians/splats", "/voxels/occupied", "/cameras/path"} <= set(names)
    try:  # a screenshot where headless WebGL renders; the server-side checks above do not need it
        rgb = client.get_render(240, 320, timeout=45)
    except Exception as e:  # noqa: BLE001 - no WebGL in this Chromium: nothing more to check here
        print(f"no screenshot: {e!r}")
        return
    from PIL import Image

    Image.fromarray(rgb).save(tmp_path / "viewer_rgb.png")
    assert rgb.shape == (240, 320, 3) and rgb.std() > 1.0  # not a blank canvas
    live.viewer.color_mode.value = "class"
    time.sleep(1.0)
    by_class = client.get_render(240, 320, timeout=45)
    Image.fromarray(by_class).save(tmp_path / "viewer_class.png")
    assert np.abs(by_class.astype(int) - rgb.astype(int)).mean() > 0.5  # the toggle recoloured the splats
    live.viewer.color_mode.value = "RGB"


def test_the_finished_run_folder_shows_what_the_run_wrote(live):
    snap = load_run(live.out)
    assert len(snap.gaussians) == live.metrics["num_gaussians"]
    fruit_points = read_point_cloud_ply(live.out / "fruit_points.ply")[0]
    # the class rule of the checkpointed backbone labels exactly the Gaussians written as fruit points
    assert int(np.sum(snap.gaussians.labels == 1)) == len(fruit_points)
    fruits_csv = (live.out / "fruits.csv").read_text().strip().splitlines()[1:]
    assert len(snap.fruits.ids) == len(fruits_csv) == live.metrics.get("fruit_count", len(fruits_csv))
    assert len(snap.camera_path) == live.metrics["viewpoints"] and len(snap.voxel_points) > 0
    live.viewer.show(snap)
    names = live.viewer.node_names()
    assert len(_names(names, "/fruits/label_")) == len(fruits_csv)
    assert not _names(names, "/candidates/")  # a finished run has no pending plan scores
    second = Browser(live.viewer.url)  # a browser opened later gets the whole scene too
    try:
        assert _wait(lambda: len(live.viewer.clients()) >= 2, 60)
    finally:
        assert second.close() == []


def test_view_command_serves_the_folder_until_ctrl_c(live):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "octosplat", "view", str(live.out), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        # as a background job of a non-interactive shell starts it: SIGINT ignored on entry
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        line = ""
        end = time.monotonic() + 240
        while "serving" not in line and time.monotonic() < end and proc.poll() is None:
            line = proc.stdout.readline()
        assert "serving" in line, f"octosplat view did not start (exit {proc.poll()})"
        fruits = len((live.out / "fruits.csv").read_text().strip().splitlines()) - 1
        status = re.compile(rf"fruits {fruits}\b")
        for _ in range(4):  # on a loaded machine the page may render before the websocket delivers
            dom = dump_dom(f"http://127.0.0.1:{port}/")
            if "Gaussian colours" in dom and status.search(dom):
                break
        assert "Gaussian colours" in dom  # the GUI reached the page
        assert status.search(dom), "the status line of the run did not reach the page"
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert _wait(lambda: port_is_free(port), 10)


def test_missing_viser_is_one_clear_line_and_no_run_starts(live, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "viser", None)  # import viser raises ImportError
    assert main(["view", str(live.out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pip install 'octosplat[view]'" in err
    out = tmp_path / "never"
    assert main(["run", str(SMOKE), "--out", str(out), "--view"]) == 2
    assert "pip install 'octosplat[view]'" in capsys.readouterr().err and not out.exists()


def test_shutdown_leaves_no_browser_process_and_frees_the_port(live):
    assert live.browser.close() == []
    assert _wait(lambda: not live.viewer.clients(), 20)  # the server saw the browser go
    live.viewer.stop()
    assert _wait(lambda: port_is_free(live.port), 10)
