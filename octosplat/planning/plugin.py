"""Registers the planning components of the core distribution: the ``graph`` planner."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_planners(register):
    from octosplat.planning.graph import GraphPlanner

    register(GraphPlanner)
