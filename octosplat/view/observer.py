"""The hook between a running mission and the viewer: after every viewpoint, the loop's maps,
camera path, last plan and fruit clusters become a snapshot the viewer shows.

:func:`live_snapshot` reads the loop through the components' interfaces and its
:class:`~octosplat.pipeline.loop.LoopState`; it changes nothing in the loop or the maps.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from octosplat.view.snapshot import MapSnapshot, camera_shape, fruit_layer, map_layers, poses

log = logging.getLogger(__name__)


def live_snapshot(loop: Any, camera_poses: list[np.ndarray], fruits: bool = True) -> MapSnapshot:
    """The map state of a running :class:`~octosplat.pipeline.loop.ActiveLoop`.

    Args:
        loop: the loop (its components ``c``, ``state``, ``last_plan`` and ``config``).
        camera_poses: [4, 4] poses (OpenCV axes to world) of the frames mapped so far.
        fruits: cluster the fruit points into fruits with volumes (the run's phenotyping
            settings) for the labels; False leaves the fruit layer empty.
    """
    c, s = loop.c, loop.state
    fov, aspect = camera_shape(c.intrinsics)
    snap = MapSnapshot(**map_layers(c.occupancy, c.backbone), fov_y=fov, aspect=aspect)
    snap.camera_path = np.asarray(s.camera_path, dtype=np.float64).reshape(-1, 3)
    snap.camera_poses = np.asarray(camera_poses, dtype=np.float64).reshape(-1, 4, 4)
    snap.plan = poses(list(s.queue))
    plan = loop.last_plan
    if plan is not None and plan.candidates:
        snap.candidates = poses(list(plan.candidates))
        snap.candidate_gains = np.array([v.gain for v in plan.candidates], dtype=np.float64)
        snap.candidate_kinds = [v.kind for v in plan.candidates]
    if fruits:
        from octosplat.eval.phenotyping import phenotype
        from octosplat.pipeline.evaluate import fruit_points

        points = fruit_points(c)
        snap.fruits = fruit_layer(phenotype(points, loop.config.eval.phenotyping), points)
    snap.viewpoints = s.viewpoints
    snap.caption = f"live: waypoint {s.waypoint_cursor + 1}/{len(loop.waypoints)}"
    return snap


class ViewerObserver:
    """A run observer (``run(..., observers=[...])``) that shows the map after every viewpoint.

    Args:
        viewer: a :class:`~octosplat.view.server.MapViewer` (or anything with ``show(snapshot)``).
        fruits: cluster fruits for the labels after every viewpoint (see :func:`live_snapshot`).

    Attributes:
        updates: snapshots shown so far.
        seconds: wall time spent building and sending them, seconds (outside the timed phases).
    """

    def __init__(self, viewer: Any, fruits: bool = True) -> None:
        self.viewer = viewer
        self.fruits = fruits
        self.camera_poses: list[np.ndarray] = []
        self.updates = 0
        self.seconds = 0.0

    def __call__(self, loop: Any, frame: Any, timing: Any) -> None:
        """Show the state after the viewpoint that produced ``frame``."""
        t0 = time.perf_counter()
        self.camera_poses.append(np.asarray(frame.T_world_cam, dtype=np.float64))
        self.viewer.show(live_snapshot(loop, self.camera_poses, fruits=self.fruits))
        self.updates += 1
        self.seconds += time.perf_counter() - t0
        log.debug("viewer: update %d took %.2f s", self.updates, time.perf_counter() - t0)
