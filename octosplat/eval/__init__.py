"""Evaluation of a run: reconstruction and novel-view metrics, phenotyping, and the run report.

Submodules: :mod:`~octosplat.eval.geometry`, :mod:`~octosplat.eval.views`,
:mod:`~octosplat.eval.phenotyping`, :mod:`~octosplat.eval.report` (with the matplotlib figures of
:mod:`~octosplat.eval.figures`), :mod:`~octosplat.eval.comparison_figures` and
:mod:`~octosplat.eval.paired` (paired differences between conditions, for the bench).
"""
