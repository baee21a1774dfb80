"""The ``greedy`` planner: the classic next-best view, the baseline the graph planner is measured against.

It takes the standard candidates of the step (reachable, collision free, scored and normalised
per category) and returns the one of highest gain whose motion from the current configuration
``ctx.edge_ok`` accepts. With ``k_exec`` > 1 it chains: each next viewpoint is the best
remaining one reachable from the last chosen one; gains are not discounted for overlap.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.interfaces import BuildContext, Planner, PluginConfig
from octosplat.core.planning import PlanningContext
from octosplat.core.types import Viewpoint


class GreedyPlannerConfig(PluginConfig):
    """Config of :class:`GreedyPlanner`."""

    type: Literal["greedy"] = "greedy"
    k_exec: int = Field(
        1,
        ge=1,
        description="Viewpoints executed before replanning: 1 is the classic next-best view; more chains "
        "the best remaining candidate reachable from the last chosen one.",
    )


class GreedyPlanner(Planner):
    """Next-best view: the candidate of highest gain the arm can move to, one per plan by default.

    Returns ``k_exec`` viewpoints at most (one with the default), best first, each reachable
    collision free from the previous one (the first from ``ctx.current``); ties go to the
    earlier candidate. Empty when no candidate has a positive gain and a free motion.
    """

    name: ClassVar[str] = "greedy"
    Config = GreedyPlannerConfig

    def __init__(
        self, config: GreedyPlannerConfig | None = None, context: BuildContext | None = None
    ) -> None:
        super().__init__(config or GreedyPlannerConfig(), context)

    def plan(self, ctx: PlanningContext) -> list[Viewpoint]:
        """Up to ``k_exec`` viewpoints chosen one at a time by gain (see the class docstring)."""
        remaining = [vp for vp in ctx.candidates() if vp.gain > 0]
        remaining.sort(key=lambda vp: -vp.gain)  # stable: the earlier wins a tie
        chosen: list[Viewpoint] = []
        last = ctx.current if ctx.current.joints is not None else None
        while remaining and len(chosen) < self.config.k_exec:
            pick = next((i for i, vp in enumerate(remaining) if self._reachable(ctx, last, vp)), None)
            if pick is None:
                break
            last = remaining.pop(pick)
            chosen.append(last)
        return chosen

    @staticmethod
    def _reachable(ctx: PlanningContext, start: Viewpoint | None, goal: Viewpoint) -> bool:
        """``ctx.edge_ok`` from ``start`` (only the goal itself when the start is unknown)."""
        q = np.asarray(goal.joints, dtype=np.float64)
        return bool(ctx.edge_ok(q if start is None else start, q))
