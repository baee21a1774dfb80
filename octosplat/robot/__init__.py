"""The arm: xArm Lite 6 model (packaged URDF), forward kinematics, reachable poses, executors.

Main entry points: :class:`~octosplat.robot.config.RobotConfig` (the ``robot:`` section),
:class:`~octosplat.robot.model.ArmModel` and
:class:`~octosplat.robot.reachability.ReachabilityTable`.
"""
