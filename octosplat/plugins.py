"""Plugin discovery and the component registry.

Plugins are modules named by entry points in the ``octosplat`` group; the built-in parts are
found the same way. Each is registered with a pluggy ``PluginManager`` under its entry-point
name; one plugin failing to import, implementing a hook that does not exist, or failing in a
hook is recorded by name, blocked in the manager, and the others still load. Components are
collected through the hook callers on first use, and lazily registered ones
(``register("module:Class", name=...)``) are imported only when built or validated, so
listing plugins and building the CLI import nothing heavy. Environment variables:

* ``OCTOSPLAT_PLUGINS``: comma-separated allow-list of entry-point or distribution names
  (set but empty: load none).
* ``OCTOSPLAT_DISABLE_PLUGINS``: comma-separated deny-list, same names.
"""

from __future__ import annotations

import importlib.metadata as md
import logging
import os
import traceback
from dataclasses import dataclass, field
from typing import Any

import pluggy

from octosplat import hookspecs
from octosplat.component_entry import ComponentEntry
from octosplat.core.errors import PluginError

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "octosplat"
COMMANDS_HOOK = "octosplat_register_commands"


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
        component_errors: ``"kind name"`` -> why that registered component failed to import
            or check (filled when components are resolved, e.g. by ``octosplat plugins --check``).
    """

    name: str
    distribution: str
    version: str
    module: str
    registered: dict[str, list[str]] = field(default_factory=dict)
    error: str | None = None
    component_errors: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready view."""
        return {
            "name": self.name,
            "distribution": self.distribution,
            "version": self.version,
            "module": self.module,
            "registered": self.registered,
            "error": self.error,
            "component_errors": self.component_errors,
        }


class Registry:
    """Component entries by kind and name, filled by plugins through a pluggy ``PluginManager``."""

    def __init__(self) -> None:
        self.components: dict[str, dict[str, ComponentEntry]] = {k: {} for k in hookspecs.KINDS}
        self.manager = pluggy.PluginManager(hookspecs.PROJECT)
        self.manager.add_hookspecs(hookspecs)
        self._infos: dict[str, PluginInfo] = {}
        self._uncollected: list[str] = []

    # -- queries ---------------------------------------------------------------------------
    @property
    def plugins(self) -> dict[str, PluginInfo]:
        """Every plugin seen (loaded or failed), by entry-point name, components collected."""
        self.collect()
        return self._infos

    def names(self, kind: str) -> list[str]:
        """Sorted names registered for ``kind`` (nothing is imported)."""
        self.collect()
        return sorted(self.components[kind])

    def entry(self, kind: str, name: str) -> ComponentEntry:
        """The registry entry of ``name`` for ``kind``, not yet resolved.

        Raises:
            PluginError: listing the registered names when ``name`` is unknown.
        """
        self.collect()
        try:
            return self.components[kind][name]
        except KeyError:
            known = ", ".join(self.names(kind)) or "none"
            raise PluginError(f"no {kind} named {name!r}; installed: {known}") from None

    def get(self, kind: str, name: str) -> type:
        """The class registered as ``name`` for ``kind``, imported on first use.

        Raises:
            PluginError: when ``name`` is unknown (listing the registered names), or when its
                plugin's module fails to import or the class fails the checks.
        """
        entry = self.entry(kind, name)
        try:
            return entry.load()
        except PluginError:
            self._record(entry)
            raise

    def configs(self, kind: str) -> list[type]:
        """The ``Config`` models of every component of ``kind``, in name order.

        A component whose config cannot be imported is left out, logged, and recorded in its
        plugin's ``component_errors``: one broken plugin does not break every config.
        """
        models = []
        for name in self.names(kind):
            entry = self.components[kind][name]
            try:
                models.append(entry.config())
            except PluginError:
                self._record(entry)
        return models

    def build(self, kind: str, config: Any, context: Any = None) -> Any:
        """Instantiate the class selected by ``config.type`` with ``(config, context)``."""
        return self.get(kind, config.type)(config, context)

    def check(self) -> bool:
        """Import and check every registered component; True when all of them are fine."""
        ok = True
        for kind in hookspecs.KINDS:
            for name in self.names(kind):
                entry = self.components[kind][name]
                try:
                    entry.config()
                    entry.load()
                except PluginError:
                    self._record(entry)
                    ok = False
        return ok and not any(info.error for info in self._infos.values())

    def _record(self, entry: ComponentEntry) -> None:
        info = self._infos.get(entry.plugin)
        key = f"{entry.kind} {entry.name}"
        if info is not None and key not in info.component_errors:
            info.component_errors[key] = entry.error or "failed"
            log.warning("%s", entry.error)

    # -- plugins -----------------------------------------------------------------------------
    def block(self, name: str) -> None:
        """Block plugin ``name``: it is unregistered, and registering it later does nothing."""
        self.manager.set_blocked(name)

    def is_blocked(self, name: str) -> bool:
        """Whether plugin ``name`` is blocked (denied, not allowed, or failed)."""
        return self.manager.is_blocked(name)

    def add_plugin(self, module: Any, info: PluginInfo) -> bool:
        """Register ``module``'s hooks with the plugin manager under ``info.name``.

        Bad hook signatures and hooks without a specification (``check_pending``) are recorded
        in ``info.error`` and the plugin is blocked. Its components are collected later
        (:meth:`collect`). Returns whether the plugin was registered.
        """
        if self.is_blocked(info.name):
            return False
        self._infos[info.name] = info
        try:
            self.manager.register(module, name=info.name)
            self.manager.check_pending()
        except Exception as e:  # pluggy.PluginValidationError, or a name already taken
            self._fail(info, f"invalid hook: {e}")
            return False
        self._uncollected.append(info.name)
        return True

    def fail_import(self, info: PluginInfo, error: BaseException) -> None:
        """Record that ``info``'s module failed to import, and block its name."""
        self._infos[info.name] = info
        self._fail(info, f"import failed: {type(error).__name__}: {error}")

    def collect(self) -> None:
        """Call the registration hooks of the plugins added since the last call.

        A plugin whose hook raises, or registers an invalid or duplicate component, keeps
        nothing it registered, is recorded in ``error`` and blocked.
        """
        while self._uncollected:
            name = self._uncollected.pop(0)
            plugin = self.manager.get_plugin(name)
            if plugin is not None:
                self._collect(plugin, self._infos[name])

    def _collect(self, plugin: Any, info: PluginInfo) -> None:
        added: list[tuple[str, str]] = []
        try:
            for kind, hook_name in hookspecs.KINDS.items():
                caller = self._caller(plugin, hook_name)
                if caller is not None:
                    caller(register=self._register_fn(kind, info, added))
        except Exception as e:
            for kind, name in added:
                self.components[kind].pop(name, None)
            info.registered = {}
            self._fail(info, f"{type(e).__name__}: {e}")

    def _caller(self, plugin: Any, hook_name: str) -> Any:
        """The hook caller of ``hook_name`` restricted to ``plugin``; None if it has no such hook."""
        if hook_name not in {hc.name for hc in self.manager.get_hookcallers(plugin) or []}:
            return None
        others = [p for _, p in self.manager.list_name_plugin() if p is not None and p is not plugin]
        return self.manager.subset_hook_caller(hook_name, remove_plugins=others)

    def _fail(self, info: PluginInfo, error: str) -> None:
        info.error = error
        self.block(info.name)
        log.warning("plugin %r (%s) not loaded: %s", info.name, info.distribution, error)
        log.debug("plugin %s failed:\n%s", info.name, traceback.format_exc())

    def _register_fn(self, kind: str, info: PluginInfo, added: list[tuple[str, str]]):
        def register(
            component: type | str, *, name: str | None = None, config: type | str | None = None
        ) -> type | str:
            """Register a component class, or lazily ``"module:Class"`` with its ``name``.

            Args:
                component: the class, or where to import it from (``"package.module:Class"``).
                name: the component's registry name; required with a string, must match the
                    class's ``name`` with a class.
                config: where its ``Config`` model lives (``"package.module:Model"`` or the
                    model), when importing it must not import the class's module.
            """
            if name is None:
                if isinstance(component, str):
                    raise PluginError(f"{kind} {component!r}: register a 'module:Class' string with name=")
                name = getattr(component, "name", None)
                if not isinstance(name, str) or not name:
                    raise PluginError(f"{kind} class {component!r} has no 'name' string")
            entry = ComponentEntry(kind, name, info.name, component, config)
            if name in self.components[kind]:
                other = self.components[kind][name].plugin
                raise PluginError(f"{kind} {name!r} is already registered by plugin {other!r}")
            self.components[kind][name] = entry
            info.registered.setdefault(kind, []).append(name)
            added.append((kind, name))
            return component

        return register

    def add_commands(self, subparsers: Any) -> None:
        """Let every loaded plugin add CLI sub-commands; a failing plugin is logged.

        Only the commands hook runs: no component is collected or imported.
        """
        for name, plugin in self.manager.list_name_plugin():
            caller = self._caller(plugin, COMMANDS_HOOK) if plugin is not None else None
            if caller is None:
                continue
            try:
                caller(subparsers=subparsers)
            except Exception as e:  # one plugin's bad command must not break the CLI
                log.warning("plugin %r failed to add commands: %s", name, e)


def _name_set(var: str) -> set[str] | None:
    raw = os.environ.get(var)
    if raw is None:
        return None
    return {p.strip() for p in raw.split(",") if p.strip()}


def load_registry() -> Registry:
    """Discover every entry point in the ``octosplat`` group and build a fresh registry.

    Entry points outside ``OCTOSPLAT_PLUGINS`` or inside ``OCTOSPLAT_DISABLE_PLUGINS`` are
    blocked in the plugin manager and never imported.
    """
    registry = Registry()
    allow = _name_set("OCTOSPLAT_PLUGINS")
    deny = _name_set("OCTOSPLAT_DISABLE_PLUGINS") or set()
    seen: set[str] = set()
    for ep in sorted(md.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        dist = ep.dist.name if ep.dist is not None else "?"
        version = ep.dist.version if ep.dist is not None else "?"
        names = {ep.name, dist}
        if names & deny or (allow is not None and not names & allow):
            registry.block(ep.name)
        if ep.name in seen:
            log.warning("entry point %r of %s shadows another and is skipped", ep.name, dist)
            continue
        seen.add(ep.name)
        if registry.is_blocked(ep.name):
            continue
        info = PluginInfo(ep.name, dist, version, ep.value)
        try:
            module = ep.load()
        except Exception as e:
            registry.fail_import(info, e)
            continue
        registry.add_plugin(module, info)
    return registry


_REGISTRY: Registry | None = None


def get_registry(reload: bool = False) -> Registry:
    """The process-wide registry, loaded on first use."""
    global _REGISTRY
    if _REGISTRY is None or reload:
        _REGISTRY = load_registry()
    return _REGISTRY
