"""What ``octosplat view RUN_DIR`` and ``octosplat run --view`` do, below the argument parser.

The command line (:mod:`octosplat.cli`) only parses; these functions start the viewer, hook it
into a run, and serve until Ctrl-C (or for a given time).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from pathlib import Path
from typing import Any

from octosplat.view.server import DEFAULT_HOST, DEFAULT_PORT, MapViewer

log = logging.getLogger(__name__)


def start_viewer(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> MapViewer:
    """Start the viewer and print its address.

    Raises:
        ViewerUnavailable: when viser is not installed.
    """
    viewer = MapViewer(host=host, port=port)
    print(f"viewer: {viewer.url}", flush=True)
    return viewer


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def serve(viewer: MapViewer, seconds: float | None = None) -> None:
    """Keep serving until Ctrl-C or SIGTERM, or for ``seconds``; then stop the server (the port
    is freed)."""
    main_thread = threading.current_thread() is threading.main_thread()
    # SIGINT too: a process started in the background by a non-interactive shell inherits SIGINT
    # ignored, and Ctrl-C (or `kill -INT`) must still stop the viewer
    stops = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.signal(sig, _interrupt) for sig in stops} if main_thread else {}
    print(
        "viewer: serving; press Ctrl-C to stop" if seconds is None else f"viewer: serving {seconds:g} s",
        flush=True,
    )
    end = None if seconds is None else time.monotonic() + float(seconds)
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def view_run_folder(folder: str | Path, host: str, port: int, seconds: float | None = None) -> int:
    """``octosplat view``: show a run folder in the browser until Ctrl-C (or ``seconds``)."""
    from octosplat.view.run_folder import load_run
    from octosplat.view.server import require_viser

    require_viser()  # a missing viser is reported before the folder is read
    snapshot = load_run(folder)  # errors in the folder come before a port is taken
    viewer = start_viewer(host, port)
    try:
        viewer.show(snapshot)
    except BaseException:
        viewer.stop()
        raise
    serve(viewer, seconds)
    return 0


def run_with_viewer(viewer: MapViewer, run: Any, **run_args: Any) -> dict:
    """``octosplat run --view``: the run with ``viewer`` updated after every viewpoint, then the
    finished run folder shown (fruits and volumes from its evaluation). The caller serves on
    (:func:`serve`); on an error the viewer is stopped.

    Args:
        viewer: a started viewer (:func:`start_viewer`).
        run: :func:`octosplat.pipeline.run.run`.
        run_args: the arguments of ``run`` (``out_dir`` names the folder shown at the end).

    Returns:
        The run's metrics.
    """
    from octosplat.view.observer import ViewerObserver
    from octosplat.view.run_folder import load_run

    try:
        metrics = run(observers=[ViewerObserver(viewer)], **run_args)
        if metrics:  # a run stopped early (stop_after) wrote no outputs to show
            viewer.show(load_run(run_args["out_dir"]))
    except BaseException:
        viewer.stop()
        raise
    return metrics
