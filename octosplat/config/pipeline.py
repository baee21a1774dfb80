"""The pipeline config: a pydantic model built at run time from the installed plugins.

Plugin sections are discriminated unions on ``type`` over every registered class's ``Config``,
so a YAML file selects any installed plugin by name and gets precise errors. Defaults are the
paper's Table II values and live in the component configs. A backbone's ``mixins`` entries are
resolved by the backbone config itself (:data:`octosplat.splat.contract.MixinConfig`).

When a layer changes a section's ``type``, :func:`restore_carried` keeps the fields the new
plugin also has (from every lower layer) and drops the others with a warning naming them.
"""

from __future__ import annotations

import difflib
import importlib
import logging
import typing
from pathlib import Path
from typing import Annotated, Any, Union

from pydantic import BaseModel, BeforeValidator, Field, ValidationError, create_model

from octosplat.config.budget import check_memory_budget
from octosplat.config.loader import Layered, Path_, apply_overrides, load_layers
from octosplat.config.sections import BagConfig, CameraConfig, EvalConfig, MissionConfig, OutputConfig
from octosplat.core.errors import ConfigError
from octosplat.core.interfaces import PluginConfig
from octosplat.plugins import Registry, get_registry

log = logging.getLogger(__name__)

# section -> (component kind, default plugin name, may be null)
PLUGIN_SECTIONS: dict[str, tuple[str, str, bool]] = {
    "scene": ("scene", "greenhouse", False),
    "segmenter": ("segmenter", "noisy_oracle", False),
    "occupancy": ("occupancy", "semantic_voxels", False),
    "backbone": ("backbone", "sgs", True),
    "planner": ("planner", "graph", False),
    "transport": ("transport", "inprocess", False),
}
GAIN_SECTIONS = {"exploration": "uvc", "exploitation": "osamcep"}

# Sections whose models live next to the component that reads them.
EXTERNAL_SECTIONS = {
    "sampler": "octosplat.planning.sampling:SamplerConfig",
    "robot": "octosplat.robot.config:RobotConfig",
}
EXECUTOR_DEFAULT = "sim"


def _import(spec: str) -> type[BaseModel]:
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr)


def _union(configs: list[type], kind: str) -> Any:
    if not configs:
        return Annotated[dict, BeforeValidator(_no_plugins(kind))]
    members = tuple(configs)
    return Annotated[Union[members], Field(discriminator="type")]  # noqa: UP007


def _no_plugins(kind: str):
    def fail(value: Any) -> Any:
        raise ValueError(f"no {kind} plugin is installed (see 'octosplat plugins')")

    return fail


def _default(kind: str, name: str, registry: Registry) -> Any:
    return Field(default_factory=lambda: {"type": name}, validate_default=True)


def fill_default_types(data: dict[str, Any]) -> dict[str, Any]:
    """Give plugin sections that only set options the default plugin's ``type``.

    ``occupancy: {resolution: 0.01}`` then tunes the default occupancy map instead of failing
    for a missing ``type``. Returns ``data`` (changed in place).
    """
    for section, (_, default, _) in PLUGIN_SECTIONS.items():
        value = data.get(section)
        if isinstance(value, dict) and "type" not in value:
            value["type"] = default
    gains = data.get("gains")
    if isinstance(gains, dict):
        for name, default in GAIN_SECTIONS.items():
            if isinstance(gains.get(name), dict) and "type" not in gains[name]:
                gains[name]["type"] = default
    robot = data.get("robot")
    if isinstance(robot, dict) and isinstance(robot.get("executor"), dict):
        robot["executor"].setdefault("type", EXECUTOR_DEFAULT)
    return data


def build_pipeline_model(registry: Registry | None = None) -> type[BaseModel]:
    """The pipeline config model for the plugins in ``registry`` (default: the installed ones)."""
    registry = registry or get_registry()
    fields: dict[str, Any] = {
        "extends": (
            str | list[str] | None,
            Field(None, description="Config file(s) this one overlays, relative to it.", exclude=True),
        )
    }
    for section, (kind, default, nullable) in PLUGIN_SECTIONS.items():
        union = _union(registry.configs(kind), kind)
        annotation = union | None if nullable else union
        fields[section] = (annotation, _default(kind, default, registry))
    gain_union = _union(registry.configs("gain"), "gain")
    gains = create_model(
        "GainsConfig",
        __base__=PluginConfig,
        __doc__="Gain metrics: one for exploration candidates, one for exploitation candidates.",
        **{name: (gain_union, _default("gain", d, registry)) for name, d in GAIN_SECTIONS.items()},
    )
    fields["gains"] = (gains, Field(default_factory=gains))
    fields["camera"] = (CameraConfig, Field(default_factory=CameraConfig))
    fields["mission"] = (MissionConfig, Field(default_factory=MissionConfig))
    fields["eval"] = (EvalConfig, Field(default_factory=EvalConfig))
    fields["output"] = (OutputConfig, Field(default_factory=OutputConfig))
    fields["bag"] = (BagConfig, Field(default_factory=BagConfig))
    for section, spec in EXTERNAL_SECTIONS.items():
        model = _import(spec)
        if section == "robot":
            executor = _union(registry.configs("executor"), "executor")
            model = create_model(
                model.__name__,
                __base__=model,
                executor=(executor, _default("executor", EXECUTOR_DEFAULT, registry)),
            )
        fields[section] = (model, Field(default_factory=model))
    order = [
        "extends",
        "scene",
        "camera",
        "segmenter",
        "occupancy",
        "backbone",
        "gains",
        "sampler",
        "planner",
        "robot",
        "transport",
        "mission",
        "eval",
        "output",
        "bag",
    ]
    ordered = {k: fields[k] for k in order}
    return create_model("PipelineConfig", __base__=PluginConfig, **ordered)


# ----------------------------------------------------------------------------- errors


def _walk_model(model: Any, data: Any, loc: tuple[Any, ...]) -> tuple[list[Any], Any]:
    """Follow ``loc`` through the raw ``data``: the user-facing path (union tags removed) and the
    pydantic model class reached (for "did you mean" hints), if any."""
    path: list[Any] = []
    node = data
    for part in loc:
        if isinstance(node, dict) and part in node:
            path.append(part)
            model = _field_model(model, part, node[part])
            node = node[part]
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            path.append(part)
            model = _item_model(model, node[part])
            node = node[part]
        elif isinstance(node, dict) and node.get("type") == part:
            continue  # the discriminator tag pydantic inserts
        elif isinstance(node, str) and node == part:
            continue  # a mixin given by name
        elif isinstance(part, str) and (part.startswith("function-") or "[" in part):
            continue
        else:
            path.append(part)
            model = None
            node = None
    return path, model


def _concrete(annotation: Any, value: Any) -> Any:
    """The model class an annotation resolves to for ``value`` (unions picked by ``type``)."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        for meta in typing.get_args(annotation)[1:]:
            resolve = getattr(meta, "concrete_model", None)
            if callable(resolve):  # a type that picks its model itself (a mixin entry)
                return resolve(value)
        return _concrete(typing.get_args(annotation)[0], value)
    if origin in (Union, getattr(__import__("types"), "UnionType", Union)):
        for arg in typing.get_args(annotation):
            m = _concrete(arg, value)
            if isinstance(m, type) and issubclass(m, BaseModel):
                tag = m.model_fields.get("type")
                if tag is None or (
                    isinstance(value, dict) and typing.get_args(tag.annotation) == (value.get("type"),)
                ):
                    return m
        return None
    if origin is list:
        return annotation
    return annotation


def _field_model(model: Any, key: Any, value: Any) -> Any:
    if not (isinstance(model, type) and issubclass(model, BaseModel)) or key not in model.model_fields:
        return None
    return _concrete(model.model_fields[key].annotation, value)


def _item_model(model: Any, value: Any) -> Any:
    if typing.get_origin(model) is list:
        return _concrete(typing.get_args(model)[0], value)
    return None


def format_errors(error: ValidationError, layered: Layered, model: type[BaseModel]) -> list[str]:
    """One ``file:line:col: section.field: message`` line per pydantic error."""
    lines = []
    for err in error.errors(include_url=False):
        path, reached = _walk_model(model, layered.data, tuple(err["loc"]))
        dotted = ".".join(str(p) for p in path) or "(top level)"
        src = layered.source_of(tuple(path))
        where = f"{src}: " if src else ""
        msg = err["msg"]
        if err["type"] == "union_tag_invalid":
            tags = [t.strip(" '") for t in err["ctx"]["expected_tags"].split(",")]
            given = err["ctx"]["tag"]
            hint = difflib.get_close_matches(str(given), tags, n=1)
            dotted = f"{dotted}.type" if path else "type"
            src = layered.source_of(tuple(path) + ("type",))
            where = f"{src}: " if src else where
            msg = f"unknown type {given!r}; installed: {', '.join(tags)}"
            if hint:
                msg += f" (did you mean {hint[0]!r}?)"
        elif err["type"] == "union_tag_not_found":
            msg = "missing 'type' (which plugin to use)"
        elif err["type"] == "extra_forbidden":
            parent = _walk_model(model, layered.data, tuple(err["loc"])[:-1])[1]
            options = (
                list(parent.model_fields)
                if isinstance(parent, type) and issubclass(parent, BaseModel)
                else []
            )
            hint = difflib.get_close_matches(str(path[-1]), options, n=1) if path else []
            msg = "unknown field" + (f" (did you mean {hint[0]!r}?)" if hint else "")
            if options:
                msg += f"; valid fields: {', '.join(o for o in options if o != 'type')}"
        elif err["type"] == "value_error" and msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if err.get("input") is not None and err["type"] not in (
            "extra_forbidden",
            "union_tag_invalid",
            "missing",
        ):
            if not isinstance(err["input"], (dict, list)):
                msg += f" (got {err['input']!r})"
        del reached
        lines.append(f"{where}{dotted}: {msg}")
    return lines


# ----------------------------------------------------------------------------- type changes


def _default_type(path: Path_) -> str | None:
    """The plugin a section at ``path`` gets when it names none (see :func:`fill_default_types`)."""
    if len(path) == 1 and path[0] in PLUGIN_SECTIONS:
        return PLUGIN_SECTIONS[path[0]][1]
    if len(path) == 2 and path[0] == "gains":
        return GAIN_SECTIONS.get(path[1])
    if path == ("robot", "executor"):
        return EXECUTOR_DEFAULT
    return None


def _locate(model: Any, data: Any, path: Path_) -> tuple[Any, Any]:
    """The value at ``path`` in ``data`` and the model class it validates against (or None)."""
    node = data
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None, None
        model = _field_model(model, key, node[key])
        node = node[key]
    return node, model


def _is_model(model: Any) -> bool:
    return isinstance(model, type) and issubclass(model, BaseModel)


def _restore(
    target: dict[str, Any],
    carried: dict[str, Any],
    model: Any,
    path: Path_,
    layered: Layered,
    carried_sources: dict[Path_, Any],
    keep_all: bool,
    dropped: list[str],
) -> None:
    """Put the ``carried`` keys that ``model`` has (all of them with ``keep_all``) into
    ``target`` where it does not set them itself; note the others in ``dropped``."""
    fields = model.model_fields if _is_model(model) else None
    for key, value in carried.items():
        fpath = path + (key,)
        if key == "type":
            continue
        if fields is not None and key not in fields and not keep_all:
            dropped.append(".".join(str(p) for p in fpath))
            continue
        if key not in target:
            sub = _field_model(model, key, value) if fields is not None and isinstance(value, dict) else None
            if not _is_model(sub):
                target[key] = value
                for p, src in carried_sources.items():
                    if p[: len(fpath)] == fpath:
                        layered.sources[p] = src
                continue
            target[key] = {}  # a nested model: restore it key by key
            if fpath in carried_sources:
                layered.sources[fpath] = carried_sources[fpath]
        if isinstance(target[key], dict) and isinstance(value, dict):
            sub = _field_model(model, key, target[key]) if fields is not None else None
            same = keep_all and target[key].get("type") == value.get("type")
            _restore(target[key], value, sub, fpath, layered, carried_sources, same, dropped)


def restore_carried(layered: Layered, model: type[BaseModel]) -> None:
    """Give every section whose ``type`` a layer changed the fields of its earlier layers that
    the new plugin also has (its own values win); drop the rest with a warning naming them.

    Changing a section to the type it already had by default (a section without ``type``
    overlaid with ``type: <default>``) keeps every field, so misspelt ones are still reported.
    """
    for path in sorted(layered.carried, key=len):
        entry = layered.carried[path]
        node, section = _locate(model, layered.data, path)
        if not isinstance(node, dict) or not _is_model(section):
            continue  # the section is gone, or its new type is unknown (reported by validation)
        new_type = node.get("type")
        old_type = entry.from_type if entry.from_type is not None else _default_type(path)
        dropped: list[str] = []
        _restore(node, entry.data, section, path, layered, entry.sources, old_type == new_type, dropped)
        if dropped:
            where = f"{entry.changed_at}: " if entry.changed_at is not None else ""
            log.warning(
                "%s%s.type changed from %r to %r: dropped %s (not fields of %r)",
                where,
                ".".join(str(p) for p in path),
                old_type,
                new_type,
                ", ".join(dropped),
                new_type,
            )
    layered.carried.clear()


# ----------------------------------------------------------------------------- entry points


def validate(layered: Layered, registry: Registry | None = None) -> BaseModel:
    """Validate merged config data into a pipeline config.

    Raises:
        ConfigError: with one line per problem, each naming the source and the field path, also
            when the run it describes would not fit in memory (:mod:`octosplat.config.budget`).
    """
    model = build_pipeline_model(registry)
    fill_default_types(layered.data)
    restore_carried(layered, model)
    fill_default_types(layered.data)
    try:
        config = model.model_validate(layered.data, context={"registry": registry or get_registry()})
    except ValidationError as e:
        raise ConfigError(format_errors(e, layered, model)) from None
    check_memory_budget(config, layered.source_of)
    return config


def load_config(
    path: str | Path | None, overrides: list[str] | None = None, registry: Registry | None = None
) -> BaseModel:
    """Load a pipeline YAML (with its ``extends`` chain), apply ``--set`` overrides, validate.

    ``path=None`` starts from the defaults alone.
    """
    layered = load_layers(path) if path is not None else Layered()
    apply_overrides(layered, overrides or [])
    return validate(layered, registry)


def dump_config(config: BaseModel) -> dict[str, Any]:
    """The resolved config as plain JSON-compatible data (``extends`` dropped)."""
    return config.model_dump(mode="json", exclude={"extends"})
