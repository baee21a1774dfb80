"""Hook specifications: how a plugin registers its components with OctoSplat.

Every hook receives a ``register`` callable; call it once per component. A class sets
``name`` (its ``type:`` in YAML) and ``Config`` (a pydantic model with ``type: Literal[name]``).
Register it by name and import path, so that listing plugins and starting the CLI import
nothing heavy; the class is imported when a config is validated or the component is built::

    from octosplat import hookimpl

    @hookimpl
    def octosplat_register_backbones(register):
        register("my_pkg.backbone:MyBackbone", name="my_backbone")
        # the Config in a light module: validating configs does not import the backbone
        register("my_pkg.other:Other", name="other", config="my_pkg.config:OtherConfig")

``register(MyBackbone)`` (the class itself) works too, and imports its module at once.

Declare the module in your distribution's ``pyproject.toml``::

    [project.entry-points.octosplat]
    my_plugin = "my_pkg.plugin"
"""

from __future__ import annotations

import pluggy

PROJECT = "octosplat"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def octosplat_register_segmenters(register):
    """Register :class:`~octosplat.core.interfaces.Segmenter` classes."""


@hookspec
def octosplat_register_occupancy_maps(register):
    """Register :class:`~octosplat.core.interfaces.OccupancyMap` classes."""


@hookspec
def octosplat_register_backbones(register):
    """Register :class:`~octosplat.core.interfaces.SplatBackbone` classes."""


@hookspec
def octosplat_register_mixins(register):
    """Register backbone mixins (:class:`~octosplat.splat.mixins.BackboneMixin` classes)."""


@hookspec
def octosplat_register_gains(register):
    """Register :class:`~octosplat.core.interfaces.GainMetric` classes."""


@hookspec
def octosplat_register_planners(register):
    """Register :class:`~octosplat.core.interfaces.Planner` classes."""


@hookspec
def octosplat_register_executors(register):
    """Register :class:`~octosplat.core.interfaces.Executor` classes."""


@hookspec
def octosplat_register_transports(register):
    """Register :class:`~octosplat.core.interfaces.Transport` classes."""


@hookspec
def octosplat_register_scenes(register):
    """Register :class:`~octosplat.core.interfaces.Scene` classes."""


@hookspec
def octosplat_register_commands(subparsers):
    """Add CLI sub-commands: ``subparsers`` is the ``octosplat`` argparse sub-parser group.

    Set ``func`` on each parser (``parser.set_defaults(func=...)``); it receives the parsed
    ``argparse.Namespace`` and returns an exit code.
    """


KINDS = {
    "segmenter": "octosplat_register_segmenters",
    "occupancy": "octosplat_register_occupancy_maps",
    "backbone": "octosplat_register_backbones",
    "mixin": "octosplat_register_mixins",
    "gain": "octosplat_register_gains",
    "planner": "octosplat_register_planners",
    "executor": "octosplat_register_executors",
    "transport": "octosplat_register_transports",
    "scene": "octosplat_register_scenes",
}
"""Component kind -> the hook that registers it."""
