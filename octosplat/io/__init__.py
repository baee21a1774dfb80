"""Run outputs on disk: atomic writes, checkpoints, and rosbag2/MCAP record and replay.

Submodules: :mod:`~octosplat.io.atomic` (every file a run writes), :mod:`~octosplat.io.checkpoint`,
:mod:`~octosplat.io.bag` (recording; re-exports the replay of :mod:`~octosplat.io.bag_replay`),
:mod:`~octosplat.io.ros_messages` (Frame <-> ROS 2 messages), :mod:`~octosplat.io.tf_tree` and
:mod:`~octosplat.io.mcap_salvage` (reading bags whose recorder died).
"""
