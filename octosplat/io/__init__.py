"""Run outputs on disk: atomic writes, checkpoints, and rosbag2/MCAP record and replay.

Submodules: :mod:`~octosplat.io.atomic`, :mod:`~octosplat.io.checkpoint`, :mod:`~octosplat.io.bag`.
"""
