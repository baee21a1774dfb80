"""Registers the planning components of the core distribution: the ``graph`` and ``greedy`` planners."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_planners(register):
    """Register the graph planner (the paper's) and the greedy next-best-view baseline."""
    register("octosplat.planning.graph:GraphPlanner", name="graph")
    register("octosplat.planning.greedy:GreedyPlanner", name="greedy")
