"""Registers the robot components of the core distribution: the joint-goal ``transport`` executor
and the ``live`` scene."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_executors(register):
    register("octosplat.robot.executor:TransportExecutor", name="transport")


@hookimpl
def octosplat_register_scenes(register):
    register("octosplat.robot.live_scene:LiveScene", name="live")
