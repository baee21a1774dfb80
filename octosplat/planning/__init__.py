"""Viewpoint planning: fruit targets, candidate sampling, collision filtering, gains, graph search.

:func:`~octosplat.planning.selection.plan_step` runs one step; the ``sampler:`` section is
:class:`~octosplat.planning.sampling.SamplerConfig`; the ``graph`` planner is
:class:`~octosplat.planning.graph.GraphPlanner`.
"""
