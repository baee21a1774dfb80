"""Evaluation of a run: reconstruction and novel-view metrics, phenotyping, and the run report.

Submodules: :mod:`~octosplat.eval.geometry`, :mod:`~octosplat.eval.views`,
:mod:`~octosplat.eval.phenotyping`, :mod:`~octosplat.eval.report` (with the Pillow drawings of
:mod:`~octosplat.eval.figures`).
"""
