"""Write a new backbone plugin distribution from the templates in ``templates/backbone``.

The distribution holds a ``pyproject.toml`` with the ``octosplat`` entry point, a config class,
a working minimal backbone (the one of ``docs/writing-plugins.md``), the hook module, a test
running the conformance kit and a README. Templates are :class:`string.Template` text
(``${name}``, ``${package}``, ...); the template folder ``package`` becomes the package's name.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata as md
import importlib.util
import keyword
import os
import re
import shutil
import string
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from octosplat import __version__
from octosplat.core.errors import ValidationError

TEMPLATE_SUFFIX = ".tmpl"
PACKAGE_FOLDER = "package"
"""The template folder renamed to the new distribution's import package."""

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class BackbonePluginNames:
    """Every name a new backbone plugin is written with (the templates' placeholders).

    Attributes:
        name: registry name, entry-point name and the YAML ``backbone.type`` (``my_blobs``).
        package: import package (``octosplat_my_blobs``).
        distribution: pip distribution name (``octosplat-my-blobs``).
        backbone_class: the backbone class (``MyBlobsBackbone``).
        config_class: its config class (``MyBlobsConfig``).
        octosplat_version: the lowest OctoSplat it declares it needs (this one's major.minor).
    """

    name: str
    package: str
    distribution: str
    backbone_class: str
    config_class: str
    octosplat_version: str


def backbone_plugin_names(name: str) -> BackbonePluginNames:
    """The names derived from a backbone's registry ``name`` (not validated; see
    :func:`validate_backbone_name`)."""
    camel = "".join(part[:1].upper() + part[1:] for part in name.split("_"))
    return BackbonePluginNames(
        name=name,
        package=f"octosplat_{name}",
        distribution=f"octosplat-{name.lower().replace('_', '-')}",
        backbone_class=f"{camel}Backbone",
        config_class=f"{camel}Config",
        octosplat_version=".".join(__version__.split(".")[:2]),
    )


def validate_backbone_name(name: str, registry: Any = None) -> BackbonePluginNames:
    """Check that ``name`` can name a new backbone plugin, and return its derived names.

    Args:
        name: the proposed registry name.
        registry: the plugin registry to check against (default: the installed plugins).

    Raises:
        ValidationError: naming the value when it is not an ASCII Python identifier starting with
            a letter, is a Python keyword, is already a registered backbone or plugin (entry-point)
            name, or its package or distribution is already installed.
    """
    field = "backbone name"
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValidationError(
            field, name, "a Python identifier of ASCII letters, digits and '_', starting with a letter"
        )
    if keyword.iskeyword(name):
        raise ValidationError(field, name, "a name that is not a Python keyword")
    if registry is None:
        from octosplat.plugins import get_registry

        registry = get_registry()
    backbones = registry.names("backbone")
    if name in backbones:
        taken = ", ".join(backbones)
        raise ValidationError(field, name, f"a name no installed backbone has (taken: {taken})")
    if name in registry.plugins:
        owner = registry.plugins[name].distribution
        raise ValidationError(field, name, f"a name no installed plugin has (plugin {name!r} of {owner})")
    names = backbone_plugin_names(name)
    if importlib.util.find_spec(names.package) is not None:
        raise ValidationError(field, name, f"a name whose package {names.package!r} is not installed yet")
    try:
        md.distribution(names.distribution)
    except md.PackageNotFoundError:
        return names
    raise ValidationError(
        field, name, f"a name whose distribution {names.distribution!r} is not installed yet"
    )


def _templates(folder: Any, parts: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], str]]:
    """Every template under ``folder`` (a resources Traversable) as (path parts, text), sorted."""
    found = []
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.is_dir():
            found += _templates(entry, (*parts, entry.name))
        elif entry.name.endswith(TEMPLATE_SUFFIX):
            found.append(((*parts, entry.name[: -len(TEMPLATE_SUFFIX)]), entry.read_text(encoding="utf-8")))
    return found


def render_backbone_plugin(names: BackbonePluginNames) -> dict[str, str]:
    """The files of a new backbone plugin: {path relative to its folder (POSIX): text}."""
    values = dataclasses.asdict(names)
    folder = resources.files("octosplat.scaffold").joinpath("templates", "backbone")
    files = {}
    for parts, text in _templates(folder):
        path = "/".join(names.package if p == PACKAGE_FOLDER else p for p in parts)
        files[path] = string.Template(text).substitute(values)
    return files


def new_backbone_plugin(name: str, directory: str | os.PathLike | None = None, registry: Any = None) -> Path:
    """Write a pip-installable backbone plugin distribution named for ``name``.

    Args:
        name: the backbone's registry name (validated by :func:`validate_backbone_name`).
        directory: the folder to create (default ``./octosplat-NAME``); it must not exist yet,
            or be an empty folder. Every file appears at once (written beside it, then moved).
        registry: the plugin registry the name is checked against (default: installed plugins).

    Returns:
        The folder written.

    Raises:
        ValidationError: for a bad ``name``, or a ``directory`` that exists and is not an empty
            folder.
    """
    names = validate_backbone_name(name, registry)
    target = Path(directory) if directory is not None else Path(f"octosplat-{name}")
    target = target.absolute()
    if target.exists() and not (target.is_dir() and not any(target.iterdir())):
        what = "a non-empty folder" if target.is_dir() else "a file"
        raise ValidationError("directory", str(target), f"a folder that does not exist yet (it is {what})")
    files = render_backbone_plugin(names)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
    try:
        for rel, text in files.items():
            path = staging / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
        if target.exists():
            target.rmdir()
        staging.rename(target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target
