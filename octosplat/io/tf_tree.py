"""A small offline TF tree: look up the pose of one frame in another at a time, from recorded /tf.

Holds the transforms of ``tf2_msgs/TFMessage`` messages read from a bag (dynamic ``/tf`` and
``/tf_static``) and composes them along the frame tree. It subscribes to nothing.

Lookup rule: the path between the two frames is found in the (undirected) frame graph; each
static edge is used as is; each dynamic edge is linearly interpolated (translation) and slerped
(rotation) between the two samples bracketing the query time when they are at most ``max_gap``
apart, else the nearest sample is used if it lies within ``tolerance``; otherwise the lookup
fails. The result is ``T_parent_child``: the pose of the target frame in the source frame.
"""

from __future__ import annotations

import bisect
from collections import defaultdict, deque

import numpy as np

from octosplat.core.geometry import invert
from octosplat.io.ros_messages import matrix_to_quaternion, quaternion_to_matrix

__all__ = ["TfTree"]


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(np.clip(d, -1.0, 1.0))
    return (np.sin((1 - t) * th) * q0 + np.sin(t * th) * q1) / np.sin(th)


class TfTree:
    """Recorded transforms between named frames.

    Args:
        tolerance: seconds a nearest dynamic sample may be from the query time.
        max_gap: largest gap in seconds between two samples that may be interpolated.
    """

    def __init__(self, tolerance: float = 0.015, max_gap: float = 0.5) -> None:
        self.tolerance_ns = int(round(tolerance * 1e9))
        self.max_gap_ns = int(round(max_gap * 1e9))
        self._static: dict[tuple[str, str], np.ndarray] = {}
        self._dynamic: dict[tuple[str, str], list[tuple[int, np.ndarray]]] = defaultdict(list)
        self._sorted = True
        self._stamps: dict[tuple[str, str], list[int]] = {}
        self._adjacent: dict[str, set[str]] = defaultdict(set)

    def add(
        self, parent: str, child: str, T_parent_child: np.ndarray, stamp: int, static: bool = False
    ) -> None:
        """Record the pose ``T_parent_child`` [4, 4] of ``child`` in ``parent`` at ``stamp`` ns."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        key = (parent, child)
        if static:
            self._static[key] = np.asarray(T_parent_child, dtype=np.float64)
        else:
            self._dynamic[key].append((int(stamp), np.asarray(T_parent_child, dtype=np.float64)))
            self._sorted = False
        self._adjacent[parent].add(child)
        self._adjacent[child].add(parent)

    @property
    def frames(self) -> set[str]:
        """Names of all frames seen."""
        return set(self._adjacent)

    def _sort(self) -> None:
        if not self._sorted:
            for key, samples in self._dynamic.items():
                samples.sort(key=lambda s: s[0])
                self._stamps[key] = [s for s, _ in samples]
            self._sorted = True

    def _path(self, source: str, target: str) -> list[str] | None:
        prev: dict[str, str | None] = {source: None}
        queue = deque([source])
        while queue:
            f = queue.popleft()
            if f == target:
                path = [f]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])  # type: ignore[arg-type]
                return path[::-1]
            for n in self._adjacent.get(f, ()):
                if n not in prev:
                    prev[n] = f
                    queue.append(n)
        return None

    def _edge(self, parent: str, child: str, stamp: int) -> np.ndarray | None:
        if (parent, child) in self._static:
            return self._static[(parent, child)]
        samples = self._dynamic.get((parent, child))
        if not samples:
            return None
        stamps = self._stamps[(parent, child)]
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            return samples[i][1]
        if 0 < i < len(stamps) and stamps[i] - stamps[i - 1] <= self.max_gap_ns:
            (t0, A), (t1, B) = samples[i - 1], samples[i]
            a = (stamp - t0) / (t1 - t0)
            T = np.eye(4)
            T[:3, :3] = quaternion_to_matrix(
                _slerp(matrix_to_quaternion(A[:3, :3]), matrix_to_quaternion(B[:3, :3]), a)
            )
            T[:3, 3] = (1 - a) * A[:3, 3] + a * B[:3, 3]
            return T
        best = min((j for j in (i - 1, i) if 0 <= j < len(stamps)), key=lambda j: abs(stamps[j] - stamp))
        return samples[best][1] if abs(stamps[best] - stamp) <= self.tolerance_ns else None

    def lookup(self, source: str, target: str, stamp: int) -> np.ndarray | None:
        """Pose [4, 4] of frame ``target`` in frame ``source`` at ``stamp`` ns, or None."""
        source, target = source.lstrip("/"), target.lstrip("/")
        if source == target:
            return np.eye(4)
        self._sort()
        path = self._path(source, target)
        if path is None:
            return None
        T = np.eye(4)
        for a, b in zip(path[:-1], path[1:]):
            if b in self._adjacent[a] and ((a, b) in self._static or (a, b) in self._dynamic):
                E = self._edge(a, b, stamp)
            else:
                E = self._edge(b, a, stamp)
                E = None if E is None else invert(E)
            if E is None:
                return None
            T = T @ E
        return T
