"""Viewpoint planning: fruit targets, candidate sampling, collision filtering, gains, planners.

:func:`~octosplat.planning.selection.plan_step` runs one step: it hands the planner a
:class:`~octosplat.core.planning.PlanningContext` (built by :mod:`~octosplat.planning.context`,
candidates from the stages in :mod:`~octosplat.planning.candidates`) and checks the plan it
returns. The ``sampler:`` section is :class:`~octosplat.planning.sampling.SamplerConfig`; the
planners are ``graph`` (:class:`~octosplat.planning.graph.GraphPlanner`) and ``greedy``
(:class:`~octosplat.planning.greedy.GreedyPlanner`).
"""
