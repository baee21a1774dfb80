"""Registers the simulator's scenes, its executor and the ``octosplat sim`` commands."""

from octosplat import hookimpl


@hookimpl
def octosplat_register_scenes(register):
    register("octosplat.sim.scenes:GreenhouseScene", name="greenhouse")
    register("octosplat.sim.scenes:LabScene", name="lab")
    register("octosplat.sim.scenes:GreenhousePotsScene", name="greenhouse_pots")


@hookimpl
def octosplat_register_executors(register):
    register("octosplat.sim.executor:SimExecutor", name="sim")


@hookimpl
def octosplat_register_commands(subparsers):
    from octosplat.sim.commands import add_commands

    add_commands(subparsers)
