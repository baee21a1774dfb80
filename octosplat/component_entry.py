"""One registered component: its name now, its class and ``Config`` imported on first use.

A plugin registers either a class or a ``"module:Class"`` string with the component's name, so
listing what is installed imports nothing heavy; the class (and its pydantic ``Config``) is
imported and checked only when a config is validated or a component is built.
"""

from __future__ import annotations

import importlib
import re
import typing
from dataclasses import dataclass, field
from typing import Any

from octosplat.core.errors import PluginError

_TARGET = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def import_object(target: str) -> Any:
    """The object named by ``"package.module:Attr"`` (``Attr`` may be dotted: ``Cls.Config``).

    Raises:
        PluginError: when ``target`` is malformed; import errors propagate unchanged.
    """
    if not _TARGET.match(target):
        raise PluginError(f"component target {target!r} is not of the form 'package.module:Name'")
    module_name, _, attr_path = target.partition(":")
    obj: Any = importlib.import_module(module_name)
    for attr in attr_path.split("."):
        obj = getattr(obj, attr)
    return obj


def check_config(config: Any, kind: str, name: str) -> type:
    """Check that ``config`` is a pydantic model whose ``type`` field is ``Literal[name]``.

    Raises:
        PluginError: naming the component and what is wrong.
    """
    fields = getattr(config, "model_fields", None)
    if fields is None or "type" not in fields:
        raise PluginError(f"{kind} {name!r}: Config must be a pydantic model with a 'type' field")
    args = typing.get_args(fields["type"].annotation)
    if tuple(args) != (name,):
        raise PluginError(f"{kind} {name!r}: Config.type must be Literal[{name!r}], got {args}")
    return config


def check_component(cls: Any, kind: str, name: str | None = None) -> str:
    """Check a component class (``name`` string, ``Config`` model) and return its name.

    Args:
        cls: the class a plugin registered or a lazy entry resolved to.
        kind: component kind (``segmenter``, ``backbone``, ...), for messages.
        name: the name it was registered under, when registered lazily.

    Raises:
        PluginError: naming the component and what is wrong.
    """
    own = getattr(cls, "name", None)
    if not isinstance(own, str) or not own:
        raise PluginError(f"{kind} class {cls!r} has no 'name' string")
    if name is not None and own != name:
        raise PluginError(f"{kind} registered as {name!r} resolves to {cls!r}, whose name is {own!r}")
    check_config(getattr(cls, "Config", None), kind, own)
    return own


@dataclass
class ComponentEntry:
    """A component in the registry, resolved to its class on first use.

    Attributes:
        kind: component kind (a key of ``octosplat.hookspecs.KINDS``).
        name: registry name, the ``type:`` a YAML file selects it by.
        plugin: entry-point name of the plugin that registered it.
        target: ``"module:Class"`` where the class lives, or the class itself.
        config_target: ``"module:Model"`` (or the model) of its ``Config`` when that lives
            somewhere lighter than the class; None: ``Class.Config``.
        error: why resolving it failed, once it has; None otherwise.
    """

    kind: str
    name: str
    plugin: str
    target: str | type
    config_target: str | type | None = None
    error: str | None = None
    _cls: type | None = field(default=None, repr=False)
    _config: type | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.target, type):
            check_component(self.target, self.kind, self.name)
            if self.config_target not in (None, self.target.Config):
                raise PluginError(f"{self.kind} {self.name!r}: config= must be the class's own Config")
            self._cls, self._config = self.target, self.target.Config
        elif isinstance(self.target, str):
            if not _TARGET.match(self.target):
                raise PluginError(
                    f"{self.kind} {self.name!r}: target {self.target!r} is not 'package.module:Class'"
                )
        else:
            raise PluginError(f"{self.kind} {self.name!r}: register a class or a 'module:Class' string")
        if self._config is None and isinstance(self.config_target, type):
            self._config = check_config(self.config_target, self.kind, self.name)

    @property
    def loaded(self) -> bool:
        """Whether the class has been imported."""
        return self._cls is not None

    def load(self) -> type:
        """The component class, imported and checked on the first call.

        Raises:
            PluginError: naming the plugin, the component and the import or check failure.
        """
        if self._cls is None:
            cls = self._resolve(self.target, "class")
            try:
                check_component(cls, self.kind, self.name)
                if self._config is None and self.config_target is not None:
                    self.config()
                if self._config is not None and cls.Config is not self._config:
                    raise PluginError(
                        f"{self.kind} {self.name!r}: {cls.__qualname__}.Config is not the registered "
                        f"config {self._config.__qualname__}"
                    )
            except PluginError as e:
                raise self._fail(str(e)) from None
            self._cls, self._config = cls, cls.Config
        return self._cls

    def config(self) -> type:
        """The component's pydantic ``Config`` model, imported on the first call.

        Only the config's module is imported when ``config_target`` names one; otherwise the
        class is loaded (:meth:`load`).

        Raises:
            PluginError: naming the plugin, the component and the failure.
        """
        if self._config is None:
            if isinstance(self.config_target, str):
                model = self._resolve(self.config_target, "config")
                try:
                    self._config = check_config(model, self.kind, self.name)
                except PluginError as e:
                    raise self._fail(str(e)) from None
            else:
                self.load()
        assert self._config is not None
        return self._config

    def _resolve(self, target: str, what: str) -> Any:
        if self.error is not None:
            raise PluginError(self.error)
        try:
            return import_object(target)
        except Exception as e:  # any failure of a plugin's module is reported, not raised raw
            raise self._fail(f"cannot import {what} {target!r}: {type(e).__name__}: {e}") from e

    def _fail(self, reason: str) -> PluginError:
        if self.error is None:
            self.error = f"{self.kind} {self.name!r} of plugin {self.plugin!r}: {reason}"
        return PluginError(self.error)
