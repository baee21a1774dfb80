"""The two interchangeable backends of the voxel map: the compiled kernels and their Python twins.

:class:`NativeKernels` wraps voxel_kernels.cpp (built on first use by :mod:`octosplat.core.native`);
:class:`ReferenceKernels` wraps :mod:`octosplat.occupancy.reference`. Both take and return numpy
arrays with the same shapes; :func:`get_kernels` picks one and falls back to the reference with a
warning when the build fails.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.core import native
from octosplat.occupancy import reference
from octosplat.occupancy.blocks import GridView
from octosplat.occupancy.frontiers import frontier_mask

log = logging.getLogger(__name__)

KERNEL_NAME = "octosplat_voxels"
SOURCES = [Path(__file__).with_name("voxel_kernels.cpp")]
HEADERS = [Path(__file__).with_name("ray_runs.h")]

EndVoxels = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""keys [M, 3] int64, votes [M, C] int64, hits [M] int32, stats [9] int64 (valid, rejected, beyond, box),
starts [M] float64 (fraction of each ray's length its walk starts at)."""

CastResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""offsets [R + 1] int64, centres [V, 3], state [V] int8, p_occ [V], class distribution [V, 1 + C]."""


def build_native() -> Any:
    """Compile (once) and load the voxel kernels; raises RuntimeError when that is impossible."""
    return native.load_extension(KERNEL_NAME, SOURCES, headers=HEADERS)


native.register_kernel(KERNEL_NAME, build_native)


def _t(a: np.ndarray) -> Any:
    import torch

    return torch.from_numpy(np.ascontiguousarray(a))


def _empty() -> Any:
    import torch

    return torch.empty(0)


class NativeKernels:
    """The compiled OpenMP kernels; ``threads`` 0 means all cores."""

    name = "native"

    def __init__(self, threads: int = 0) -> None:
        import torch

        self._ext = build_native()
        self.threads = threads if threads > 0 else max(1, torch.get_num_threads())

    def frame_ends_depth(
        self,
        depth: np.ndarray,
        labels: np.ndarray | None,
        conf: np.ndarray | None,
        K: np.ndarray,
        T: np.ndarray,
        inv_res: float,
        max_range: float,
        num_classes: int,
        shared_start: float,
    ) -> EndVoxels:
        """See :func:`octosplat.occupancy.reference.frame_ends_depth`."""
        out = self._ext.frame_ends_depth(
            _t(depth.astype(np.float32, copy=False)),
            _empty() if labels is None else _t(labels.astype(np.int64, copy=False)),
            _empty() if conf is None else _t(conf.astype(np.float32, copy=False)),
            _t(np.asarray(K, dtype=np.float64)),
            _t(np.asarray(T, dtype=np.float64).reshape(16)),
            float(inv_res),
            float(max_range),
            int(num_classes),
            float(shared_start),
            self.threads,
        )
        return tuple(t.numpy() for t in out)  # type: ignore[return-value]

    def frame_ends_points(
        self,
        points: np.ndarray,
        origin: np.ndarray,
        labels: np.ndarray | None,
        conf: np.ndarray | None,
        inv_res: float,
        max_range: float,
        num_classes: int,
        shared_start: float,
    ) -> EndVoxels:
        """See :func:`octosplat.occupancy.reference.frame_ends_points`."""
        out = self._ext.frame_ends_points(
            _t(np.asarray(points, dtype=np.float64)),
            _t(np.asarray(origin, dtype=np.float64)),
            _empty() if labels is None else _t(labels.astype(np.int64, copy=False)),
            _empty() if conf is None else _t(conf.astype(np.float32, copy=False)),
            float(inv_res),
            float(max_range),
            int(num_classes),
            float(shared_start),
            self.threads,
        )
        return tuple(t.numpy() for t in out)  # type: ignore[return-value]

    def apply_frame(
        self,
        origin_vox: np.ndarray,
        keys: np.ndarray,
        votes: np.ndarray,
        hits: np.ndarray,
        starts: np.ndarray,
        range_vox: float,
        grid: GridView,
        block_coords: np.ndarray,
        alloc: np.ndarray,
        pool: np.ndarray,
        visits: np.ndarray,
        params: np.ndarray,
        frame: int,
        labelled: bool,
    ) -> np.ndarray:
        """See :func:`octosplat.occupancy.reference.apply_frame` (edits the grid and pool in place)."""
        import torch

        out = self._ext.apply_frame(
            _t(origin_vox),
            _t(keys),
            _t(votes),
            _t(hits),
            _t(starts),
            float(range_vox),
            torch.from_numpy(grid.block_index),
            _t(grid.meta),
            torch.from_numpy(block_coords),
            torch.from_numpy(alloc),
            torch.from_numpy(pool),
            torch.from_numpy(visits),
            _t(params.astype(np.float32)),
            int(frame),
            bool(labelled),
            self.threads,
        )
        return out.numpy()

    def cast_rays(
        self,
        origins: np.ndarray,
        dirs: np.ndarray,
        tmax: np.ndarray,
        grid: GridView,
        pool: np.ndarray,
        resolution: float,
        threshold: float,
        prior: float,
    ) -> CastResult:
        """See :func:`octosplat.occupancy.reference.cast_rays`."""
        import torch

        out = self._ext.cast_rays(
            _t(origins),
            _t(dirs),
            _t(tmax),
            torch.from_numpy(grid.block_index),
            _t(grid.meta),
            torch.from_numpy(pool),
            float(resolution),
            float(threshold),
            float(prior),
            self.threads,
        )
        return tuple(t.numpy() for t in out)  # type: ignore[return-value]

    def voxel_states(self, pool: np.ndarray, idx: np.ndarray | None, n: int, threshold: float) -> np.ndarray:
        """See :func:`octosplat.occupancy.reference.voxel_states`."""
        import torch

        ids = _empty().long() if idx is None else _t(np.asarray(idx, dtype=np.int64))
        return self._ext.voxel_states(
            torch.from_numpy(pool), ids, int(n), float(threshold), self.threads
        ).numpy()

    def frontier_mask(self, states: np.ndarray) -> np.ndarray:
        """See :func:`octosplat.occupancy.frontiers.frontier_mask`."""
        return self._ext.frontier_mask(_t(np.asarray(states, dtype=np.int8)), self.threads).numpy()


class ReferenceKernels:
    """The pure-Python twins: slow, obvious, and bit-identical to :class:`NativeKernels`."""

    name = "reference"

    def frame_ends_depth(self, depth, labels, conf, K, T, *args) -> EndVoxels:  # noqa: D102
        return reference.frame_ends_depth(
            depth, labels, conf, np.asarray(K, dtype=np.float64), np.asarray(T), *args
        )

    def frame_ends_points(self, *args) -> EndVoxels:  # noqa: D102
        return reference.frame_ends_points(*args)

    def apply_frame(self, *args) -> np.ndarray:  # noqa: D102
        return reference.apply_frame(*args)

    def cast_rays(self, *args) -> CastResult:  # noqa: D102
        return reference.cast_rays(*args)

    def voxel_states(self, pool, idx, n, threshold) -> np.ndarray:  # noqa: D102
        return reference.voxel_states(pool, idx, n, threshold)

    def frontier_mask(self, states) -> np.ndarray:  # noqa: D102
        return frontier_mask(states)


def get_kernels(kind: str = "native", threads: int = 0) -> NativeKernels | ReferenceKernels:
    """The backend named ``kind`` (``"native"`` or ``"reference"``); native falls back with a warning."""
    return native.native_or_reference(
        kind,
        lambda: NativeKernels(threads),
        ReferenceKernels,
        "voxel kernels unavailable, using the slow Python reference",
        log,
    )
