"""The ``graph`` planner: best-first search over a joint-space neighbour graph of scored viewpoints.

Nodes are the current configuration and the candidates (with joints); each node is joined to its
``n_near`` nearest neighbours in joint space (edges are undirected). From the current node, a
priority queue expands the node of highest utility, each node once; a newly reached node's
utility is its predecessor's plus its own gain (``sum``, the paper's rule) or plus the part of
its gain over voxels no node on the path has seen (``union``). The path to the highest-utility
node is backtracked and its first ``k_exec`` viewpoints are returned.

From a :class:`~octosplat.core.planning.PlanningContext` the planner takes the standard
candidates, the motion check for every graph edge and, for ``union``, the voxel sets.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.interfaces import BuildContext, Planner, PluginConfig
from octosplat.core.planning import PlanningContext
from octosplat.core.types import Viewpoint

log = logging.getLogger(__name__)

EdgeCheck = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``(q_a [E, 6], q_b [E, 6]) -> [E] bool``: True where the motion between them is allowed."""


class GraphPlannerConfig(PluginConfig):
    """Config of :class:`GraphPlanner`; defaults are the paper's Table II."""

    type: Literal["graph"] = "graph"
    n_near: int = Field(4, ge=1, description="N_near: neighbours of each node in joint space.")
    k_exec: int = Field(
        4, ge=1, description="K_exec: viewpoints of the best path executed before replanning."
    )
    utility: Literal["sum", "union"] = Field(
        "sum",
        description="sum: path utility adds node gains (the paper); union: each node adds its gain's share "
        "over voxels not seen earlier on the path (no double counting of overlapping views).",
    )


@dataclass
class SearchResult:
    """The last search, for inspection and reports.

    Attributes:
        path: node indices from the current node (0) to the best node.
        nodes: candidate index of each node after the start (node ``i + 1`` is candidate
            ``nodes[i]``; candidates without joints or gain are not nodes).
        utility: [n + 1] utility of every node (-inf where never reached).
        predecessor: [n + 1] predecessor node (-1 for the start and unreached nodes).
        edges: [E, 2] undirected edges of the graph.
        expanded: number of nodes expanded.
    """

    path: list[int] = field(default_factory=list)
    nodes: list[int] = field(default_factory=list)
    utility: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predecessor: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    expanded: int = 0


def neighbour_edges(q: np.ndarray, n_near: int) -> np.ndarray:
    """[E, 2] undirected edges (i < j) joining each row of ``q`` [N, D] to its ``n_near`` nearest
    rows (Euclidean, ties by index)."""
    n = len(q)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    d = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    k = min(n_near, n - 1)
    near = np.argsort(d, axis=1, kind="stable")[:, :k]
    pairs = np.stack([np.repeat(np.arange(n), k), near.reshape(-1)], axis=1)
    pairs = np.sort(pairs, axis=1)
    return np.unique(pairs, axis=0)


def best_first(
    gains: np.ndarray,
    edges: np.ndarray,
    voxels: Sequence[np.ndarray] | None = None,
) -> SearchResult:
    """Best-first utility search from node 0 over an undirected graph.

    Args:
        gains: [n] gain of every node (node 0, the start, is not counted).
        edges: [E, 2] undirected edges.
        voxels: per node, the int64 ids of the voxels its view informs about; given, a node adds
            ``gain * |voxels \\ seen on the path| / |voxels|`` (a node with no voxels adds its gain).

    Returns:
        The search result; the path ends at the reached node of highest utility (the first
        reached on ties; only the start when nothing is reachable).
    """
    n = len(gains)
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges:
        nbrs[int(a)].append(int(b))
        nbrs[int(b)].append(int(a))
    utility = np.full(n, -np.inf)
    pred = np.full(n, -1, dtype=np.int64)
    utility[0] = 0.0
    if voxels is not None:
        # voxel sets as rows of a boolean matrix over every id seen: unions are ORs
        sizes = np.array([len(v) for v in voxels])
        universe, inverse = np.unique(
            np.concatenate([np.asarray(v, np.int64) for v in voxels]), return_inverse=True
        )
        masks = np.zeros((n, len(universe)), dtype=bool)
        masks[np.repeat(np.arange(n), sizes), inverse.reshape(-1)] = True
        sizes = masks.sum(axis=1)
        seen = np.zeros_like(masks)
        seen[0] = masks[0]  # what the current view already sees
    expanded = np.zeros(n, dtype=bool)
    order = np.full(n, n, dtype=np.int64)  # when a node got its utility, for deterministic ties
    order[0] = 0
    tick = 1
    heap = [(-0.0, 0, 0)]
    count = 0
    while heap:
        neg, _, i = heapq.heappop(heap)
        if expanded[i] or -neg < utility[i]:
            continue  # stale entry
        expanded[i] = True
        count += 1
        for j in sorted(nbrs[i]):
            if expanded[j]:
                continue
            if voxels is None:
                u = utility[i] + gains[j]
            else:
                share = np.count_nonzero(masks[j] & ~seen[i]) / sizes[j] if sizes[j] else 1.0
                u = utility[i] + gains[j] * share
            if u > utility[j]:
                utility[j], pred[j] = u, i
                if voxels is not None:
                    seen[j] = seen[i] | masks[j]
                order[j] = tick
                tick += 1
                heapq.heappush(heap, (-u, int(order[j]), j))
    reached = np.flatnonzero(np.isfinite(utility))
    best = int(reached[np.lexsort((order[reached], -utility[reached]))[0]])
    path = [best]
    while pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    return SearchResult(path=path[::-1], utility=utility, predecessor=pred, edges=edges, expanded=count)


class GraphPlanner(Planner):
    """Joint-space graph of scored viewpoints searched best-first (Zaenker et al. 2023, as in the paper)."""

    name: ClassVar[str] = "graph"
    Config = GraphPlannerConfig

    def __init__(self, config: GraphPlannerConfig | None = None, context: BuildContext | None = None) -> None:
        super().__init__(config or GraphPlannerConfig(), context)
        self.last: SearchResult = SearchResult()

    def plan(self, ctx: PlanningContext) -> list[Viewpoint]:
        """The first ``k_exec`` viewpoints of the best path over ``ctx.candidates()`` from
        ``ctx.current``; every graph edge passes ``ctx.edge_ok``; ``union`` scores paths with
        ``ctx.voxels`` of the candidates."""
        candidates = ctx.candidates()
        voxels = ctx.voxels(candidates) if self.config.utility == "union" else None
        return self.search(candidates, ctx.current, voxels=voxels, edge_ok=ctx.edge_ok)

    def search(
        self,
        candidates: Sequence[Viewpoint],
        current: Viewpoint,
        voxels: Sequence[np.ndarray] | None = None,
        edge_ok: EdgeCheck | None = None,
    ) -> list[Viewpoint]:
        """The first ``k_exec`` viewpoints of the best path from ``current``.

        Args:
            candidates: scored viewpoints (``gain`` set) with joints; ones without joints or
                with a non-finite gain are left out.
            current: the arm's current viewpoint; its joints anchor the graph.
            voxels: per candidate, voxel ids its view informs about (needed for ``union``;
                without them ``union`` falls back to ``sum``).
            edge_ok: optional motion check ``(q_a [E, 6], q_b [E, 6]) -> [E] bool``; edges it
                rejects are removed before the search.

        Returns:
            Viewpoints in execution order (empty when no candidate can be reached).
        """
        usable = [i for i, vp in enumerate(candidates) if vp.joints is not None and np.isfinite(vp.gain)]
        if len(usable) < len(candidates):
            log.warning("graph: %d candidates without joints or gain left out", len(candidates) - len(usable))
        nodes = [candidates[i] for i in usable]
        if not nodes:
            self.last = SearchResult(path=[0], utility=np.zeros(1), predecessor=-np.ones(1, np.int64))
            return []
        q_nodes = np.stack([np.asarray(vp.joints, dtype=np.float64) for vp in nodes])
        if current.joints is None:
            log.warning(
                "graph: current viewpoint has no joints; joining it to the candidate of the nearest camera"
            )
            nearest = int(np.argmin([np.linalg.norm(vp.position - current.position) for vp in nodes]))
            q_start = q_nodes[nearest]
        else:
            q_start = np.asarray(current.joints, dtype=np.float64)
        q = np.vstack([q_start, q_nodes])
        edges = neighbour_edges(q, self.config.n_near)
        if edge_ok is not None and len(edges):
            edges = edges[np.asarray(edge_ok(q[edges[:, 0]], q[edges[:, 1]]), dtype=bool)]
        gains = np.concatenate([[0.0], [max(float(vp.gain), 0.0) for vp in nodes]])
        node_voxels = None
        if self.config.utility == "union":
            if voxels is None:
                log.warning("graph: utility 'union' without voxel sets; summing gains")
            else:
                node_voxels = [np.zeros(0, dtype=np.int64)] + [
                    np.unique(np.asarray(voxels[i], dtype=np.int64)) for i in usable
                ]
        self.last = best_first(gains, edges, node_voxels)
        self.last.nodes = usable
        return [nodes[i - 1] for i in self.last.path[1 : 1 + self.config.k_exec]]
