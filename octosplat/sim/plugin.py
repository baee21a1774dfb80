"""Registers the simulator's scenes, its executor and the ``octosplat sim`` commands."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_scenes(register):
    from octosplat.sim.scenes import GreenhousePotsScene, GreenhouseScene, LabScene

    register(GreenhouseScene)
    register(LabScene)
    register(GreenhousePotsScene)


@hookimpl
def octosplat_register_executors(register):
    from octosplat.sim.executor import SimExecutor

    register(SimExecutor)


@hookimpl
def octosplat_register_commands(subparsers):
    from octosplat.sim.preview import add_commands

    add_commands(subparsers)
