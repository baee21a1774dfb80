"""Registers the robot components of the core distribution: the joint-goal ``transport`` executor."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_executors(register):
    from octosplat.robot.executor import TransportExecutor

    register(TransportExecutor)
