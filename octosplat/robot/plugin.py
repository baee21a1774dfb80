"""Registers the robot components of the core distribution: the joint-goal ``transport`` executor,
the ``live`` scene and the ``octosplat sim-robot`` command."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_executors(register):
    register("octosplat.robot.executor:TransportExecutor", name="transport")


@hookimpl
def octosplat_register_scenes(register):
    register("octosplat.robot.live_scene:LiveScene", name="live")


@hookimpl
def octosplat_register_commands(subparsers):
    from octosplat.robot.commands import add_commands

    add_commands(subparsers)
