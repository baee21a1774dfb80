"""Registers the robot components of the core distribution: the joint-goal ``transport`` executor
and the ``live`` scene."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_executors(register):
    from octosplat.robot.executor import TransportExecutor

    register(TransportExecutor)


@hookimpl
def octosplat_register_scenes(register):
    from octosplat.robot.live_scene import LiveScene

    register(LiveScene)
