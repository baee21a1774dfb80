"""The browser viewer: a viser server that draws :class:`~octosplat.view.snapshot.MapSnapshot`\\ s.

:class:`MapViewer` owns the server, the scene nodes (one group per layer, under fixed names)
and a small GUI (Gaussian colours RGB / class, one checkbox per layer, a status line). It
computes no map data: every array comes from the snapshot, shaped by :mod:`octosplat.view.scene`.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from octosplat.core.errors import OctoSplatError
from octosplat.view.scene import (
    CLASS_RGB,
    camera_orientations,
    class_colors,
    fruit_label_text,
    gain_colors,
    polyline_segments,
    subsample,
)
from octosplat.view.snapshot import MapSnapshot

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080

LAYERS = ("gaussians", "voxels", "frontiers", "cameras", "candidates", "plan", "fruits")
"""Scene groups, each drawn under ``/<layer>`` and shown or hidden by its own checkbox."""

COLOR_MODES = ("RGB", "class")
"""How the Gaussians are coloured: their own colour or their class (:data:`CLASS_RGB`)."""

CAMERA_RGB = (30, 90, 230)
FRONTIER_RGB = (0, 200, 220)
PLAN_RGB = (255, 140, 0)
FRUIT_POINT_RGB = CLASS_RGB[1]


class _HandshakeNoise(logging.Filter):
    """Drops the websocket library's traceback for a connection closed before its handshake
    (browsers' speculative connections); every other record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != "opening handshake failed"


def _quiet_handshakes() -> None:
    server_log = logging.getLogger("websockets.server")
    if not any(isinstance(f, _HandshakeNoise) for f in server_log.filters):
        server_log.addFilter(_HandshakeNoise())


class ViewerUnavailable(OctoSplatError):
    """viser, the browser viewer's library, is not installed."""


def require_viser() -> Any:
    """The ``viser`` module.

    Raises:
        ViewerUnavailable: with the install command when viser is missing.
    """
    try:
        import viser
    except ImportError as e:
        raise ViewerUnavailable(
            f"the viewer needs viser ({e}); install it with: pip install 'octosplat[view]'"
        ) from e
    return viser


class MapViewer:
    """A local web viewer of the map, updated with :meth:`show`.

    Args:
        host: interface to serve on (default only this machine).
        port: TCP port; viser takes the next free one when it is busy (see :attr:`port`).
        max_gaussians: Gaussians sent to the browser at most (a random subset beyond).
        frustum_scale: size of the camera frustums, metres.

    Use as a context manager, or call :meth:`stop`, to end the server and release the port.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        max_gaussians: int = 300_000,
        frustum_scale: float = 0.04,
    ) -> None:
        viser = require_viser()
        _quiet_handshakes()
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self.max_gaussians = int(max_gaussians)
        self.frustum_scale = float(frustum_scale)
        self.snapshot: MapSnapshot | None = None
        self._lock = threading.RLock()
        self._nodes: dict[str, list[Any]] = {layer: [] for layer in LAYERS}
        self._framed = False
        self._stopped = False
        gui = self.server.gui
        self.status = gui.add_markdown("waiting for the first viewpoint")
        self.color_mode = gui.add_dropdown("Gaussian colours", COLOR_MODES, initial_value=COLOR_MODES[0])
        self.color_mode.on_update(lambda _: self._redraw_gaussians())
        self.toggles = {}
        with gui.add_folder("Layers"):
            for layer in LAYERS:
                box = gui.add_checkbox(layer, initial_value=True)
                box.on_update(lambda _, layer=layer: self._set_visible(layer))
                self.toggles[layer] = box

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def host(self) -> str:
        """The interface served on."""
        return str(self.server.get_host())

    @property
    def port(self) -> int:
        """The TCP port actually served on."""
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """Address to open in a browser."""
        return f"http://{self.host}:{self.port}/"

    def stop(self) -> None:
        """Stop the server and its threads; the port is free afterwards (again: nothing)."""
        if not self._stopped:
            self._stopped = True
            self.server.stop()

    def __enter__(self) -> MapViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- state for callers and tests -----------------------------------------------------------
    def node_names(self) -> list[str]:
        """Names of the scene nodes this viewer drew (sorted)."""
        with self._lock:
            return sorted(h.name for handles in self._nodes.values() for h in handles)

    def clients(self) -> dict[int, Any]:
        """Connected browsers by client id (viser client handles)."""
        return self.server.get_clients()

    # -- drawing -----------------------------------------------------------------------------
    def show(self, snapshot: MapSnapshot) -> None:
        """Replace what every connected (and future) browser shows with ``snapshot``."""
        with self._lock, self.server.atomic():
            self.snapshot = snapshot
            self._draw_gaussians(snapshot)
            self._draw_voxels(snapshot)
            self._draw_cameras(snapshot)
            self._draw_candidates(snapshot)
            self._draw_plan(snapshot)
            self._draw_fruits(snapshot)
            self.status.content = self._status_text(snapshot)
            if not self._framed:
                self._frame_camera(snapshot)
        self.server.flush()

    def _replace(self, layer: str, handles: list[Any]) -> None:
        # a node re-added under the same name has already replaced the old one; remove only the
        # nodes the new snapshot no longer has
        names = {h.name for h in handles}
        for h in self._nodes[layer]:
            if h.name not in names:
                h.remove()
        visible = bool(self.toggles[layer].value)
        for h in handles:
            h.visible = visible
        self._nodes[layer] = handles

    def _set_visible(self, layer: str) -> None:
        with self._lock:
            for h in self._nodes[layer]:
                h.visible = bool(self.toggles[layer].value)

    def _redraw_gaussians(self) -> None:
        with self._lock:
            if self.snapshot is not None:
                self._draw_gaussians(self.snapshot)

    def _draw_gaussians(self, s: MapSnapshot) -> None:
        g = s.gaussians
        if g is None or not len(g):
            self._replace("gaussians", [])
            return
        keep = subsample(len(g), self.max_gaussians)
        rgb = (
            g.rgbs[keep]
            if self.color_mode.value == "RGB"
            else class_colors(g.labels[keep]).astype(np.float32) / 255.0
        )
        h = self.server.scene.add_gaussian_splats(
            "/gaussians/splats", g.centers[keep], g.covariances[keep], rgb, g.opacities[keep]
        )
        self._replace("gaussians", [h])

    def _draw_voxels(self, s: MapSnapshot) -> None:
        scene, out = self.server.scene, []
        if len(s.voxel_points):
            out.append(
                scene.add_point_cloud(
                    "/voxels/occupied",
                    s.voxel_points.astype(np.float32),
                    class_colors(s.voxel_labels),
                    point_size=0.5 * s.voxel_size,
                    point_shape="square",
                    point_shading="flat",
                )
            )
        self._replace("voxels", out)
        out = []
        if len(s.frontiers):
            out.append(
                scene.add_point_cloud(
                    "/frontiers/centroids",
                    s.frontiers.astype(np.float32),
                    FRONTIER_RGB,
                    point_size=0.6 * s.voxel_size,
                    point_shape="circle",
                )
            )
        self._replace("frontiers", out)

    def _frusta(
        self, s: MapSnapshot, prefix: str, T: np.ndarray, colors: np.ndarray | tuple, scale: float
    ) -> list[Any]:
        wxyz, pos = camera_orientations(T)
        cols = np.broadcast_to(np.asarray(colors, dtype=np.uint8).reshape(-1, 3), (len(pos), 3))
        return [
            self.server.scene.add_camera_frustum(
                f"{prefix}/{i}",
                fov=s.fov_y,
                aspect=s.aspect,
                scale=scale,
                thickness=0.002,
                color=tuple(int(c) for c in cols[i]),
                wxyz=wxyz[i],
                position=pos[i],
            )
            for i in range(len(pos))
        ]

    def _draw_cameras(self, s: MapSnapshot) -> None:
        out = self._frusta(s, "/cameras/frustum", s.camera_poses, CAMERA_RGB, self.frustum_scale)
        segments = polyline_segments(s.camera_path)
        if len(segments):
            out.append(
                self.server.scene.add_line_segments("/cameras/path", segments, CAMERA_RGB, thickness=0.004)
            )
        self._replace("cameras", out)

    def _draw_candidates(self, s: MapSnapshot) -> None:
        colors = gain_colors(s.candidate_gains)
        self._replace(
            "candidates", self._frusta(s, "/candidates/view", s.candidates, colors, 0.6 * self.frustum_scale)
        )

    def _draw_plan(self, s: MapSnapshot) -> None:
        out = self._frusta(s, "/plan/next", s.plan, PLAN_RGB, self.frustum_scale)
        start = s.camera_path[-1:] if len(s.camera_path) else np.zeros((0, 3))
        path = np.concatenate([start, s.plan[:, :3, 3]]) if len(s.plan) else np.zeros((0, 3))
        segments = polyline_segments(path)
        if len(segments):
            out.append(self.server.scene.add_line_segments("/plan/path", segments, PLAN_RGB, thickness=0.006))
        self._replace("plan", out)

    def _draw_fruits(self, s: MapSnapshot) -> None:
        scene, f, out = self.server.scene, s.fruits, []
        if len(f.points):
            out.append(
                scene.add_point_cloud(
                    "/fruits/points", f.points.astype(np.float32), FRUIT_POINT_RGB, point_size=0.004
                )
            )
        for fid, centroid, volume in zip(f.ids, f.centroids, f.volumes):
            out.append(
                scene.add_label(
                    f"/fruits/label_{int(fid)}", fruit_label_text(fid, volume), position=tuple(centroid)
                )
            )
        self._replace("fruits", out)

    def _status_text(self, s: MapSnapshot) -> str:
        n_g = 0 if s.gaussians is None else len(s.gaussians)
        total_cm3 = float(np.sum(s.fruits.volumes)) * 1e6
        lines = [
            f"**{s.caption or 'OctoSplat map'}**",
            f"viewpoints {s.viewpoints} · Gaussians {n_g:,} · occupied voxels {len(s.voxel_points):,}"
            f" · frontiers {len(s.frontiers)}",
            f"candidates {len(s.candidates)} · planned {len(s.plan)} · fruits {len(s.fruits.ids)}"
            f" ({total_cm3:.1f} cm³)",
        ]
        return "  \n".join(lines)

    def _frame_camera(self, s: MapSnapshot) -> None:
        pts = [
            p
            for p in (s.voxel_points, s.gaussians.centers if s.gaussians else None)
            if p is not None and len(p)
        ]
        if not pts:
            return
        allp = np.concatenate([np.asarray(p, dtype=np.float64) for p in pts])
        center = np.median(allp, axis=0)
        radius = float(np.percentile(np.linalg.norm(allp - center, axis=1), 90)) + 0.1
        eye = s.camera_path[-1] if len(s.camera_path) else center + np.array([-1.0, 0.0, 0.5])
        direction = eye - center
        direction /= max(float(np.linalg.norm(direction)), 1e-9)
        self.server.initial_camera.look_at = center
        self.server.initial_camera.position = center + 2.5 * radius * direction
        self._framed = True
