"""Plugin discovery and the component registry.

Plugins are modules named by entry points in the ``octosplat`` group; the built-in parts are
found the same way. One plugin failing to import, or implementing a hook that does not exist,
is recorded by name and the others still load. Environment variables:

* ``OCTOSPLAT_PLUGINS``: comma-separated allow-list of entry-point or distribution names
  (set but empty: load none).
* ``OCTOSPLAT_DISABLE_PLUGINS``: comma-separated deny-list, same names.
"""

from __future__ import annotations

import importlib.metadata as md
import logging
import os
import traceback
import typing
from dataclasses import dataclass, field
from typing import Any

import pluggy

from octosplat import hookspecs
from octosplat.core.errors import PluginError

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "octosplat"


@dataclass
class PluginInfo:
    """One entry point: where it came from, what it registered, and whether it failed.

    Attributes:
        name: entry-point name.
        distribution: name of the installed distribution that declares it.
        version: that distribution's version.
        module: the module the entry point points at.
        registered: component kind -> names this plugin registered.
        error: why the plugin was not loaded, or None.
    """

    name: str
    distribution: str
    version: str
    module: str
    registered: dict[str, list[str]] = field(default_factory=dict)
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready view."""
        return {
            "name": self.name,
            "distribution": self.distribution,
            "version": self.version,
            "module": self.module,
            "registered": self.registered,
            "error": self.error,
        }


@dataclass
class Entry:
    """A registered component class and the plugin that provided it."""

    cls: type
    plugin: str


class Registry:
    """Component classes by kind and name, filled by plugins."""

    def __init__(self) -> None:
        self.components: dict[str, dict[str, Entry]] = {k: {} for k in hookspecs.KINDS}
        self.plugins: dict[str, PluginInfo] = {}
        self.manager = pluggy.PluginManager(hookspecs.PROJECT)
        self.manager.add_hookspecs(hookspecs)

    # -- queries ---------------------------------------------------------------------------
    def names(self, kind: str) -> list[str]:
        """Sorted names registered for ``kind``."""
        return sorted(self.components[kind])

    def get(self, kind: str, name: str) -> type:
        """The class registered as ``name`` for ``kind``.

        Raises:
            PluginError: listing the registered names when ``name`` is unknown.
        """
        try:
            return self.components[kind][name].cls
        except KeyError:
            known = ", ".join(self.names(kind)) or "none"
            raise PluginError(f"no {kind} named {name!r}; installed: {known}") from None

    def configs(self, kind: str) -> list[type]:
        """The ``Config`` models of every class of ``kind``, in name order."""
        return [self.components[kind][n].cls.Config for n in self.names(kind)]

    def build(self, kind: str, config: Any, context: Any = None) -> Any:
        """Instantiate the class selected by ``config.type`` with ``(config, context)``."""
        return self.get(kind, config.type)(config, context)

    # -- registration ----------------------------------------------------------------------
    def add_plugin(self, module: Any, info: PluginInfo) -> None:
        """Register ``module``'s hooks and collect what it registers.

        Failures (bad hook signatures, unknown hooks, exceptions in a hook, invalid classes)
        are recorded in ``info.error``; nothing the plugin registered is kept then.
        """
        self.plugins[info.name] = info
        try:
            self.manager.register(module, name=info.name)
        except Exception as e:  # pluggy.PluginValidationError and friends
            if self.manager.get_plugin(info.name) is not None or info.name in dict(
                self.manager.list_name_plugin()
            ):
                self.manager.unregister(name=info.name)
            info.error = f"invalid hook: {e}"
            return
        unknown = [hc.name for hc in self.manager.get_hookcallers(module) or [] if not hc.has_spec()]
        if unknown:
            self.manager.unregister(name=info.name)
            info.error = "unknown hook(s): " + ", ".join(sorted(unknown))
            return
        added: list[tuple[str, str]] = []
        try:
            for kind, hook_name in hookspecs.KINDS.items():
                for impl in getattr(self.manager.hook, hook_name).get_hookimpls():
                    if impl.plugin_name != info.name:
                        continue
                    impl.function(register=self._register_fn(kind, info, added))
        except Exception as e:
            for kind, name in added:
                self.components[kind].pop(name, None)
            info.registered = {}
            self.manager.unregister(name=info.name)
            info.error = f"{type(e).__name__}: {e}"

    def _register_fn(self, kind: str, info: PluginInfo, added: list[tuple[str, str]]):
        def register(cls: type) -> type:
            name = _check_component(cls, kind)
            if name in self.components[kind]:
                other = self.components[kind][name].plugin
                raise PluginError(f"{kind} {name!r} is already registered by plugin {other!r}")
            self.components[kind][name] = Entry(cls, info.name)
            info.registered.setdefault(kind, []).append(name)
            added.append((kind, name))
            return cls

        return register

    def add_commands(self, subparsers: Any) -> None:
        """Let every loaded plugin add CLI sub-commands; a failing plugin is logged."""
        for impl in self.manager.hook.octosplat_register_commands.get_hookimpls():
            try:
                impl.function(subparsers=subparsers)
            except Exception as e:  # one plugin's bad command must not break the CLI
                log.warning("plugin %r failed to add commands: %s", impl.plugin_name, e)


def _check_component(cls: Any, kind: str) -> str:
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise PluginError(f"{kind} class {cls!r} has no 'name' string")
    config = getattr(cls, "Config", None)
    fields = getattr(config, "model_fields", None)
    if fields is None or "type" not in fields:
        raise PluginError(f"{kind} {name!r}: Config must be a pydantic model with a 'type' field")
    args = typing.get_args(fields["type"].annotation)
    if tuple(args) != (name,):
        raise PluginError(f"{kind} {name!r}: Config.type must be Literal[{name!r}], got {args}")
    return name


def _name_set(var: str) -> set[str] | None:
    raw = os.environ.get(var)
    if raw is None:
        return None
    return {p.strip() for p in raw.split(",") if p.strip()}


def load_registry() -> Registry:
    """Discover every entry point in the ``octosplat`` group and build a fresh registry."""
    registry = Registry()
    allow = _name_set("OCTOSPLAT_PLUGINS")
    deny = _name_set("OCTOSPLAT_DISABLE_PLUGINS") or set()
    for ep in sorted(md.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        dist = ep.dist.name if ep.dist is not None else "?"
        version = ep.dist.version if ep.dist is not None else "?"
        names = {ep.name, dist}
        if names & deny or (allow is not None and not names & allow):
            continue
        if ep.name in registry.plugins:
            log.warning("entry point %r of %s shadows another and is skipped", ep.name, dist)
            continue
        info = PluginInfo(ep.name, dist, version, ep.value)
        try:
            module = ep.load()
        except Exception as e:
            info.error = f"import failed: {type(e).__name__}: {e}"
            log.debug("plugin %s failed:\n%s", ep.name, traceback.format_exc())
            registry.plugins[info.name] = info
            continue
        registry.add_plugin(module, info)
    for info in registry.plugins.values():
        if info.error:
            log.warning("plugin %r (%s) not loaded: %s", info.name, info.distribution, info.error)
    return registry


_REGISTRY: Registry | None = None


def get_registry(reload: bool = False) -> Registry:
    """The process-wide registry, loaded on first use."""
    global _REGISTRY
    if _REGISTRY is None or reload:
        _REGISTRY = load_registry()
    return _REGISTRY
