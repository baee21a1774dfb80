"""Memory budget of a pipeline config: an estimate of what a run will hold, checked at validation.

An absurd but schema-valid combination (a millimetre voxel map over a large box, an 8192 x 8192
camera over hundreds of viewpoints) should be a clear config error naming the field, not an
out-of-memory abort hours into a mission. The estimate is an order of magnitude, not a bound:
it assumes the views do not overlap, so a realistic config stays far below it.

What is counted (constants below, per part):
    * frames: the camera's pixels times :data:`FRAME_BYTES_PER_PIXEL`, :data:`FRAMES_IN_FLIGHT`
      frames at a time (queue, segmentation, mapping);
    * keyframes: every viewpoint's keyframe at the backbone's mapping resolution;
    * Gaussians: one per mapping pixel of the first view, then :data:`NEW_GAUSSIANS_PER_PIXEL`
      of each later view's pixels (the paper's SGS-SLAM: 1.48 M Gaussians over 72 views at
      320 x 240), each :data:`GAUSSIAN_BYTES`;
    * voxels: the occupancy map's voxels inside each view's frustum up to its ``max_range``
      (at most one voxel per pixel per voxel step along the ray), summed over the viewpoints and
      capped by the map's box (``bounds_min``/``bounds_max`` or ``max_extent`` per axis).

A mission over rows (``mission.rows``) holds one row's keyframes and Gaussians at a time (each
row's viewpoints) and the voxels of all its rows.

This module reads the validated config only; it never builds a component.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from octosplat.core.errors import ConfigError

FRAME_BYTES_PER_PIXEL = 64
"""Bytes per camera pixel of one frame in flight: colour, depth, labels, confidence, ground truth
and the renderer's buffers."""
FRAMES_IN_FLIGHT = 4
"""Frames alive at once (transport queue, segmentation, occupancy and splat mapping)."""
KEYFRAME_BYTES_PER_PIXEL = 19
"""Bytes per mapping pixel of a stored keyframe: uint8 RGB, float32 depth, int64 label, float32
confidence."""
GAUSSIAN_BYTES = 17 * 4 * 4
"""Bytes per Gaussian: 17 float32 values (mean, quaternion, scales, opacity, colour, semantics),
each with its gradient and two Adam moments."""
NEW_GAUSSIANS_PER_PIXEL = 0.25
"""Gaussians a view after the first adds per mapping pixel (densification where the map is thin)."""
VOXEL_BYTES = 16
"""Bytes per stored voxel: three float32 class log-odds and a visit counter."""
DEFAULT_WAYPOINTS = 6
"""Waypoints assumed when ``mission.waypoints`` is null (a scene's row has six)."""

GiB = float(1 << 30)


@dataclass(frozen=True)
class BudgetPart:
    """One part of the estimate.

    Attributes:
        name: what is stored (``"voxels"``, ``"Gaussians"``, ...).
        fields: dotted config paths that set its size, most decisive first.
        nbytes: estimated bytes.
        detail: how the number came about, for the error message.
    """

    name: str
    fields: tuple[str, ...]
    nbytes: float
    detail: str


@dataclass(frozen=True)
class MemoryEstimate:
    """The parts of a config's estimated memory use.

    Attributes:
        parts: one entry per part, in the order of the module docstring.
    """

    parts: tuple[BudgetPart, ...]

    @property
    def total(self) -> float:
        """Estimated bytes of all parts."""
        return float(sum(p.nbytes for p in self.parts))

    def largest(self) -> BudgetPart:
        """The part that needs the most memory."""
        return max(self.parts, key=lambda p: p.nbytes)


def _get(section: Any, name: str, default: Any = None) -> Any:
    """A field of a section that may be absent or null (third-party plugins, null backbone)."""
    return default if section is None else getattr(section, name, default)


def _number(value: Any, default: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


def estimate_memory(config: Any) -> MemoryEstimate:
    """Estimate the memory a run of the validated pipeline ``config`` holds (see the module docstring).

    Args:
        config: a validated pipeline config (:func:`octosplat.config.pipeline.validate`).

    Returns:
        The estimate by part, bytes.
    """
    camera = config.camera
    k = camera.intrinsics()
    pixels = float(k.width) * float(k.height)
    mission = config.mission
    waypoints = mission.waypoints
    n_waypoints = len(waypoints) if waypoints else DEFAULT_WAYPOINTS
    views = float(max(1, n_waypoints)) * float(mission.viewpoints_per_waypoint)
    cam_fields = ("camera.width", "camera.height")
    parts = [
        BudgetPart(
            "frames",
            cam_fields,
            pixels * FRAME_BYTES_PER_PIXEL * FRAMES_IN_FLIGHT,
            f"{k.width}x{k.height} pixels, {FRAMES_IN_FLIGHT} frames at a time",
        )
    ]
    backbone = config.backbone
    if backbone is not None:
        downscale = max(1.0, _number(_get(backbone, "downscale", 1), 1.0))
        mapped = math.floor(k.width / downscale) * math.floor(k.height / downscale)
        parts.append(
            BudgetPart(
                "keyframes",
                ("mission.viewpoints_per_waypoint", *cam_fields, "backbone.downscale"),
                views * mapped * KEYFRAME_BYTES_PER_PIXEL,
                f"{views:.0f} viewpoints of {mapped} mapping pixels",
            )
        )
        gaussians = mapped * (1.0 + NEW_GAUSSIANS_PER_PIXEL * (views - 1.0))
        parts.append(
            BudgetPart(
                "Gaussians",
                (*cam_fields, "backbone.downscale", "mission.viewpoints_per_waypoint"),
                gaussians * GAUSSIAN_BYTES,
                f"about {gaussians:.3g} Gaussians over {views:.0f} viewpoints",
            )
        )
    rows = len(mission.rows) if mission.rows else 1
    parts.append(_voxel_part(config.occupancy, k, pixels, views * rows))
    return MemoryEstimate(tuple(parts))


def _voxel_part(occupancy: Any, k: Any, pixels: float, views: float) -> BudgetPart:
    res = _number(_get(occupancy, "resolution"), 0.0)
    if res <= 0.0:
        return BudgetPart("voxels", ("occupancy.resolution",), 0.0, "no resolution to estimate from")
    reach = _number(_get(occupancy, "max_range", 1.0), 1.0)
    voxel = res**3
    frustum = reach**3 * k.width * k.height / (3.0 * k.fx * k.fy)  # pyramid to max_range, m^3
    per_view = min(frustum / voxel, pixels * math.ceil(reach / res))
    lo, hi = _get(occupancy, "bounds_min"), _get(occupancy, "bounds_max")
    if lo is not None and hi is not None:
        box = math.prod(max(0.0, float(b) - float(a)) for a, b in zip(lo, hi))
        where = "the bounds box"
    else:
        box = _number(_get(occupancy, "max_extent", math.inf), math.inf) ** 3
        where = "max_extent per axis"
    voxels = min(views * per_view, box / voxel)
    return BudgetPart(
        "voxels",
        ("occupancy.resolution", "occupancy.max_range"),
        voxels * VOXEL_BYTES,
        f"about {voxels:.3g} voxels of {res:g} m over {views:.0f} views, capped by {where}",
    )


def available_memory() -> int | None:
    """Bytes of memory a new allocation can get now, or None where that cannot be read.

    psutil when installed, else ``MemAvailable`` of ``/proc/meminfo``; a cgroup v2 limit
    (``/sys/fs/cgroup/memory.max``) lowers it.
    """
    avail: int | None = None
    try:
        import psutil

        avail = int(psutil.virtual_memory().available)
    except Exception:  # psutil missing or unsupported here
        try:
            with open("/proc/meminfo") as fh:
                for line in fh:
                    if line.startswith("MemAvailable:"):
                        avail = int(line.split()[1]) * 1024
                        break
        except (OSError, ValueError, IndexError):
            avail = None
    limit = _cgroup_headroom()
    if limit is not None:
        avail = limit if avail is None else min(avail, limit)
    return avail


def _cgroup_headroom() -> int | None:
    base = "/sys/fs/cgroup"
    try:
        with open(os.path.join(base, "memory.max")) as fh:
            text = fh.read().strip()
        if text == "max":
            return None
        limit = int(text)
        with open(os.path.join(base, "memory.current")) as fh:
            used = int(fh.read().strip())
    except (OSError, ValueError):
        return None
    return max(0, limit - used)


def check_memory_budget(
    config: Any,
    source_of: Callable[[tuple[Any, ...]], Any] | None = None,
    available: int | None = None,
) -> MemoryEstimate:
    """Raise when the estimated memory of ``config`` exceeds the memory available.

    Args:
        config: a validated pipeline config.
        source_of: maps a key path to where it was set (``Layered.source_of``), for the message.
        available: bytes to compare with (default: :func:`available_memory`; when that is
            unknown the estimate is returned unchecked).

    Returns:
        The estimate.

    Raises:
        ConfigError: one line naming the field behind the largest part, its estimate, the total
            and the memory available.
    """
    estimate = estimate_memory(config)
    avail = available_memory() if available is None else int(available)
    if avail is None or estimate.total <= avail:
        return estimate
    part = estimate.largest()
    field = part.fields[0]
    src = source_of(tuple(field.split("."))) if source_of is not None else None
    where = f"{src}: " if src else ""
    raise ConfigError(
        [
            f"{where}{field}: the run would need about {estimate.total / GiB:.1f} GiB of memory, "
            f"{part.nbytes / GiB:.1f} GiB of it for {part.name} ({part.detail}; set by "
            f"{', '.join(part.fields)}), but only {avail / GiB:.1f} GiB is available"
        ]
    )
