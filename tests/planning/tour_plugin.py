"""A third-party planner plugin written against the documented planner contract only.

It imports nothing but ``octosplat.hookimpl`` and the core contracts (``core.interfaces``,
``core.planning``, ``core.types``) and registers two planners through the planner hook:

* ``survey``: visits joint configurations given in its config, in order, skipping any the arm
  cannot move to from the last visited one (``ctx.edge_ok``); it makes its own viewpoints with
  ``ctx.arm`` and ignores the standard candidates. ``check_motions: false`` trusts the list.
* ``nearest_tour``: the standard candidates (``ctx.candidates()``) with a positive gain,
  visited nearest-first in joint space, each reachable from the previous one.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat import hookimpl
from octosplat.core.interfaces import Planner, PluginConfig
from octosplat.core.planning import PlanningContext
from octosplat.core.types import Viewpoint


class SurveyPlanner(Planner):
    """Fixed joint configurations, in order, skipping those it cannot reach."""

    name: ClassVar[str] = "survey"

    class Config(PluginConfig):
        type: Literal["survey"] = "survey"
        views: list[list[float]] = Field(
            default_factory=list, description="Joint configurations [6] to visit, radians."
        )
        check_motions: bool = Field(True, description="Skip views ctx.edge_ok rejects.")

    def plan(self, ctx: PlanningContext) -> list[Viewpoint]:
        chosen: list[Viewpoint] = []
        last = ctx.current
        for q in self.config.views:
            q = np.asarray(q, dtype=np.float64)
            vp = Viewpoint(
                ctx.arm.camera_pose_world(q, ctx.T_world_base)[0],
                kind="exploration",
                joints=q,
                T_world_base=ctx.T_world_base,
            )
            if self.config.check_motions and not ctx.edge_ok(last, vp):
                continue
            chosen.append(vp)
            last = vp
        return chosen


class NearestTourPlanner(Planner):
    """The standard candidates with a positive gain, nearest first in joint space."""

    name: ClassVar[str] = "nearest_tour"

    class Config(PluginConfig):
        type: Literal["nearest_tour"] = "nearest_tour"
        views: int = Field(4, ge=1, description="Viewpoints per plan.")

    def plan(self, ctx: PlanningContext) -> list[Viewpoint]:
        remaining = [vp for vp in ctx.candidates() if vp.gain > 0]
        chosen: list[Viewpoint] = []
        last = ctx.current
        while remaining and len(chosen) < self.config.views:
            order = np.argsort([np.linalg.norm(vp.joints - last.joints) for vp in remaining], kind="stable")
            pick = next((int(i) for i in order if ctx.edge_ok(last, remaining[int(i)])), None)
            if pick is None:
                break
            last = remaining.pop(pick)
            chosen.append(last)
        return chosen


@hookimpl
def octosplat_register_planners(register):
    register(SurveyPlanner)
    register(NearestTourPlanner)
