"""Read-outs of a live pyoctomap tree for the ``octomap`` map: voxel log-odds, leaves, ray casts.

:class:`NativeOctree` reads OctoMap's nodes in place through octree_kernels.cpp (compiled on first
use, OpenMP); :class:`ReferenceOctree` does the same through pyoctomap's own Python API (``search``,
``begin_leafs``) and the Python ray walk of :mod:`octosplat.occupancy.reference`. Both take and
return numpy arrays of the same shapes; tests compare them. Nothing here writes to a tree.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from octosplat.core import native
from octosplat.occupancy.reference import ray_walk

log = logging.getLogger(__name__)

KERNEL_NAME = "octosplat_octree"
SOURCES = [Path(__file__).with_name("octree_kernels.cpp")]
HEADERS = [Path(__file__).with_name("ray_runs.h")]
TREE_HALF_KEYS = 32768
"""OctoMap's key offset: voxel keys in [-32768, 32768) are representable."""

CastResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""offsets [R + 1] int64, centres [V, 3], state [V] int8, p_occ [V], class distribution [V, 1 + C]."""


def build_native() -> Any:
    """Compile (once) and load the octree kernels; raises RuntimeError when that is impossible."""
    return native.load_extension(KERNEL_NAME, SOURCES, headers=HEADERS)


native.register_kernel(KERNEL_NAME, build_native)


def root_address(tree: Any) -> int:
    """Address of the tree's root node (0 for an empty tree), as pyoctomap hands it out."""
    return int(tree.getRoot()._get_ptr_addr())


def occupancy_probability(logodds: np.ndarray) -> np.ndarray:
    """[N] float64 OctoMap's ``probability`` of float32 log-odds [N] (NaN, unknown: 0.5)."""
    v = np.asarray(logodds, dtype=np.float64)
    with np.errstate(over="ignore"):
        p = 1.0 - 1.0 / (1.0 + np.exp(v))
    return np.where(np.isnan(v), 0.5, p)


def pack_keys(keys: np.ndarray) -> np.ndarray:
    """[N] int64 packed voxel keys [N, 3] (|key| < 2^20 per axis), the semantic layer's index."""
    k = np.asarray(keys, dtype=np.int64) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def class_distribution(
    keys: np.ndarray, logodds: np.ndarray, sem_keys: np.ndarray, sem_h: np.ndarray
) -> np.ndarray:
    """[N, 1 + C] ``[1 - p_occ, p_occ * softmax(h)]`` of voxel keys [N, 3] with tree log-odds [N].

    ``h`` is the voxel's row of the semantic layer (sorted packed keys ``sem_keys`` [S], class
    log-odds ``sem_h`` [S, C]); a voxel without one gets uniform classes. Unknown voxels (NaN
    log-odds) have ``p_occ`` 0.5.
    """
    C = sem_h.shape[1]
    p = occupancy_probability(logodds)
    q = np.full((len(p), C), 1.0 / C)
    if len(sem_keys) and len(p):
        packed = pack_keys(keys)
        pos = np.clip(np.searchsorted(sem_keys, packed), 0, len(sem_keys) - 1)
        found = sem_keys[pos] == packed
        h = sem_h[pos[found]].astype(np.float64)
        e = np.exp(h - h.max(axis=1, keepdims=True))
        q[found] = e / e.sum(axis=1, keepdims=True)
    return np.concatenate([(1.0 - p)[:, None], p[:, None] * q], axis=1)


def states_of(logodds: np.ndarray, threshold: float) -> np.ndarray:
    """[N] int8 UNKNOWN (-1, NaN) / FREE (0) / OCCUPIED (1, float32 log-odds >= ``threshold``)."""
    v = np.asarray(logodds, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        occ = v >= np.float32(threshold)
    return np.where(np.isnan(v), -1, occ.astype(np.int8)).astype(np.int8)


class NativeOctree:
    """The compiled read-outs; ``threads`` 0 means all cores.

    Raises:
        RuntimeError: when the kernels cannot be built, or when they read a probe tree differently
            from pyoctomap's own ``search`` (an OctoMap whose node layout is not 1.10's).
    """

    name = "native"

    def __init__(self, threads: int = 0) -> None:
        import torch

        self._ext = build_native()
        self.threads = threads if threads > 0 else max(1, torch.get_num_threads())
        _check_layout(self)

    def logodds(self, tree: Any, keys: np.ndarray) -> np.ndarray:
        """See :meth:`ReferenceOctree.logodds`."""
        import torch

        k = torch.from_numpy(np.ascontiguousarray(keys, dtype=np.int64).reshape(-1, 3))
        return self._ext.lookup(root_address(tree), k, self.threads).numpy()

    def leaves(self, tree: Any, resolution: float) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`ReferenceOctree.leaves`."""
        keys, values = self._ext.leaves(root_address(tree))
        return keys.numpy(), values.numpy()

    def cast(
        self,
        tree: Any,
        origins: np.ndarray,
        dirs: np.ndarray,
        tmax: np.ndarray,
        threshold: float,
        sem_keys: np.ndarray,
        sem_h: np.ndarray,
        resolution: float,
    ) -> CastResult:
        """See :meth:`ReferenceOctree.cast`."""
        import torch

        def t(a: np.ndarray, dtype: Any) -> Any:
            return torch.from_numpy(np.ascontiguousarray(a, dtype=dtype))

        out = self._ext.cast_rays(
            root_address(tree),
            t(origins, np.float64),
            t(dirs, np.float64),
            t(tmax, np.float64),
            float(threshold),
            t(sem_keys, np.int64),
            t(sem_h, np.float32),
            float(resolution),
            self.threads,
        )
        return tuple(x.numpy() for x in out)  # type: ignore[return-value]


class ReferenceOctree:
    """The same read-outs through pyoctomap's Python API: slow (a Python call per voxel), obvious."""

    name = "reference"

    def logodds(self, tree: Any, keys: np.ndarray) -> np.ndarray:
        """[N] float32 log-odds of voxel keys [N, 3] (``floor(p / resolution)``), NaN where unknown.

        Keys outside OctoMap's range are unknown; each voxel is found with ``search`` at its centre.
        """
        k = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
        out = np.full(len(k), np.nan, dtype=np.float32)
        res = float(tree.getResolution())
        inside = np.all((k >= -TREE_HALF_KEYS) & (k < TREE_HALF_KEYS), axis=1)
        for i in np.flatnonzero(inside):
            node = tree.search((k[i].astype(np.float64) + 0.5) * res)
            if node is not None:
                out[i] = node.getLogOdds()
        return out

    def leaves(self, tree: Any, resolution: float) -> tuple[np.ndarray, np.ndarray]:
        """Every leaf voxel, pruned leaves expanded: keys [N, 3] int64 and float32 log-odds [N].

        In OctoMap's leaf-iterator order; a pruned leaf's voxels x-major, then y, then z.
        (pyoctomap's own ``extractPointCloud`` shifts unpruned leaves by half a voxel in 1.2.2, so
        the leaves are walked and each value is read with ``search``.)
        """
        centres, values = [], []
        for leaf in tree.begin_leafs():
            c = np.asarray(leaf.getCoordinate(), dtype=np.float64)
            node = tree.search(c)
            if node is None:
                continue
            n = max(1, int(round(leaf.getSize() / resolution)))
            if n == 1:
                centres.append(c[None])
            else:
                ax = (np.arange(n) - (n - 1) / 2.0) * resolution
                centres.append(np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3) + c)
            values.append(np.full(len(centres[-1]), node.getLogOdds(), dtype=np.float32))
        if not centres:
            return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.float32)
        keys = np.floor(np.concatenate(centres) / resolution).astype(np.int64)
        return keys, np.concatenate(values)

    def cast(
        self,
        tree: Any,
        origins: np.ndarray,
        dirs: np.ndarray,
        tmax: np.ndarray,
        threshold: float,
        sem_keys: np.ndarray,
        sem_h: np.ndarray,
        resolution: float,
    ) -> CastResult:
        """Walk rays (voxel units) up to their first occupied voxel (included) or their range.

        Args:
            tree: the pyoctomap ``OcTree``.
            origins: [R, 3] ray origins; dirs: [R, 3] unit directions; tmax: [R] ranges; voxel units.
            threshold: OctoMap's occupancy threshold as log-odds.
            sem_keys: [S] sorted packed keys and sem_h: [S, C] class log-odds of the semantic layer.
            resolution: voxel edge, metres.

        Returns:
            offsets [R + 1] int64, centres [V, 3] float64 (m), state [V] int8, p_occ [V] float64
            (0.5 unknown) and :func:`class_distribution` [V, 1 + C].
        """
        offsets, keys, values = [0], [], []
        for r in range(len(origins)):
            for key in ray_walk(origins[r], dirs[r], float(tmax[r])):
                v = self.logodds(tree, np.array([key]))[0]
                keys.append(key)
                values.append(v)
                if v >= np.float32(threshold):
                    break
            offsets.append(len(keys))
        k = np.array(keys, dtype=np.int64).reshape(-1, 3)
        v = np.array(values, dtype=np.float32)
        probs = class_distribution(k, v, sem_keys, sem_h)
        return (
            np.array(offsets, dtype=np.int64),
            (k + 0.5) * resolution,
            states_of(v, threshold),
            occupancy_probability(v),
            probs,
        )


def _check_layout(backend: NativeOctree) -> None:
    """Compare the compiled look-ups with pyoctomap's ``search`` on a small probe tree."""
    import pyoctomap

    tree = pyoctomap.OcTree(0.1)
    rng = np.random.default_rng(0)
    keys = rng.integers(-40, 40, size=(64, 3))
    for k, v in zip(keys, rng.uniform(-2.0, 3.0, size=len(keys))):
        tree.updateNode((k + 0.5) * 0.1, float(v))
    for dx in range(2):  # eight equal siblings: a node OctoMap prunes
        for dy in range(2):
            for dz in range(2):
                tree.updateNode((np.array([40 + dx, 40 + dy, 40 + dz]) + 0.5) * 0.1, -1.5)
    tree.updateInnerOccupancy()
    probe = np.concatenate([keys, keys + 1, [[40, 40, 40], [41, 41, 41], [90, 0, 0]]])
    ours = backend.logodds(tree, probe)
    ref = ReferenceOctree().logodds(tree, probe)
    if not np.array_equal(np.isnan(ours), np.isnan(ref)) or not np.array_equal(
        ours[~np.isnan(ours)], ref[~np.isnan(ref)]
    ):
        raise RuntimeError("the octree kernels read OctoMap's nodes differently from pyoctomap's search")


def get_octree_access(kind: str = "native", threads: int = 0) -> NativeOctree | ReferenceOctree:
    """The backend named ``kind`` (``"native"`` or ``"reference"``); native falls back with a warning."""
    return native.native_or_reference(
        kind,
        lambda: NativeOctree(threads),
        ReferenceOctree,
        "octree kernels unavailable, using the slow pyoctomap reference",
        log,
    )
