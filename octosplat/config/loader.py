"""Layered YAML loading: ``extends`` chains, deep merge, ``--set`` overrides, source positions.

Layers, lowest first: the files an ``extends:`` key names (recursively, relative to the file),
then the file itself, then ``--set a.b=value`` overrides (values parsed as YAML). Mappings merge
key by key; lists and scalars replace; a mapping whose ``type`` changes replaces the old one
(so options of the previous plugin do not linger). Every value remembers where it was set, so
validation errors can point at ``file:line:column``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from octosplat.core.errors import ConfigError

Path_ = tuple[Any, ...]


@dataclass(frozen=True)
class Source:
    """Where a value came from: a file position or a command-line override."""

    file: str
    line: int | None = None
    column: int | None = None

    def __str__(self) -> str:
        if self.line is None:
            return self.file
        return f"{self.file}:{self.line}:{self.column}"


@dataclass
class Layered:
    """Merged config data plus the source of every key path."""

    data: dict[str, Any] = field(default_factory=dict)
    sources: dict[Path_, Source] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)

    def source_of(self, path: Path_) -> Source | None:
        """The source of ``path`` or of its closest ancestor that has one."""
        for n in range(len(path), -1, -1):
            src = self.sources.get(tuple(path[:n]))
            if src is not None:
                return src
        return None


def _node_to_python(node: yaml.Node, file: str, path: Path_, sources: dict[Path_, Source]) -> Any:
    """Convert a composed YAML node, recording the start mark of every value."""
    sources[path] = Source(file, node.start_mark.line + 1, node.start_mark.column + 1)
    if isinstance(node, yaml.MappingNode):
        out: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            key = _scalar(key_node)
            if key in out:
                raise ConfigError(
                    [
                        f"{file}:{key_node.start_mark.line + 1}:{key_node.start_mark.column + 1}: "
                        f"duplicate key {key!r}"
                    ]
                )
            out[key] = _node_to_python(value_node, file, path + (key,), sources)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_node_to_python(v, file, path + (i,), sources) for i, v in enumerate(node.value)]
    return _scalar(node)


def _scalar(node: yaml.Node) -> Any:
    """Construct a scalar (or a key) exactly as ``yaml.safe_load`` would."""
    return yaml.SafeLoader("").construct_object(node, deep=True)


def read_yaml(path: Path) -> tuple[dict[str, Any], dict[Path_, Source]]:
    """Parse one YAML mapping with positions.

    Raises:
        ConfigError: ``file:line:col: YAML syntax error ...`` or when the top level is not a mapping.
    """
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError([f"{file}: cannot read config: {e.strerror or e}"]) from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"{file}:{mark.line + 1}:{mark.column + 1}" if mark else file
        problem = " ".join(p for p in (e.context, e.problem) if p)
        raise ConfigError([f"{where}: YAML syntax error: {problem}"]) from None
    except yaml.YAMLError as e:
        raise ConfigError([f"{file}: YAML error: {e}"]) from None
    if node is None:
        return {}, {}
    sources: dict[Path_, Source] = {}
    data = _node_to_python(node, file, (), sources)
    if not isinstance(data, dict):
        raise ConfigError(
            [f"{file}:1:1: the top level must be a mapping of sections, got {type(data).__name__}"]
        )
    return data, sources


def merge(base: Layered, data: dict[str, Any], sources: dict[Path_, Source], prefix: Path_ = ()) -> None:
    """Deep-merge ``data`` (with its ``sources``) into ``base`` at ``prefix``, in place."""
    target = base.data
    for key in prefix:
        target = target[key]
    for key, value in data.items():
        path = prefix + (key,)
        old = target.get(key)
        if (
            isinstance(value, dict)
            and isinstance(old, dict)
            and ("type" not in value or value.get("type") == old.get("type"))
        ):
            if path in sources:
                base.sources.setdefault(path, sources[path])
            merge(base, value, sources, path)
            continue
        _drop_sources(base.sources, path)
        target[key] = _copy(value)
        for p, s in sources.items():
            if p[: len(path)] == path:
                base.sources[p] = s


def _drop_sources(sources: dict[Path_, Source], path: Path_) -> None:
    for p in [p for p in sources if p[: len(path)] == path]:
        del sources[p]


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def load_layers(path: str | Path, _chain: tuple[Path, ...] = ()) -> Layered:
    """Read ``path`` and everything its ``extends`` key names, merged lowest first."""
    path = Path(path)
    resolved = path.resolve()
    if resolved in _chain:
        cycle = " -> ".join(str(p) for p in _chain + (resolved,))
        raise ConfigError([f"{path}: 'extends' forms a cycle: {cycle}"])
    data, sources = read_yaml(path)
    parents = data.pop("extends", None)
    sources.pop(("extends",), None)
    layered = Layered()
    if parents is not None:
        names = [parents] if isinstance(parents, str) else parents
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ConfigError(
                [f"{sources.get((), Source(str(path)))}: 'extends' must be a file name or a list of them"]
            )
        for name in names:
            parent = path.parent / name
            if not parent.exists():
                raise ConfigError([f"{path}: 'extends' names {name!r}, which does not exist ({parent})"])
            sub = load_layers(parent, _chain + (resolved,))
            merge(layered, sub.data, sub.sources)
            layered.files.extend(sub.files)
    merge(layered, data, sources)
    layered.files.append(str(path))
    return layered


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b.c=value`` into its key path and its YAML-parsed value.

    Raises:
        ConfigError: when there is no ``=`` or the key path is empty.
    """
    if "=" not in text:
        raise ConfigError([f"--set {text}: expected KEY=VALUE, e.g. --set backbone.iterations=30"])
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in parts):
        raise ConfigError([f"--set {text}: the key must be a dotted path like backbone.iterations"])
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError([f"--set {text}: the value is not valid YAML: {e}"]) from None
    return parts, value


def apply_overrides(layered: Layered, overrides: list[str]) -> None:
    """Apply ``--set`` overrides in order, each recorded as its own source."""
    for text in overrides:
        parts, value = parse_override(text)
        nested: Any = value
        for key in reversed(parts):
            nested = {key: nested}
        src = Source(f"--set {text}")
        sources = {tuple(parts[:n]): src for n in range(1, len(parts) + 1)}
        for p in list(_all_paths(value, tuple(parts))):
            sources[p] = src
        container = layered.data
        for key in parts[:-1]:
            if not isinstance(container.get(key), dict):
                container[key] = {}
            container = container[key]
        merge(layered, nested, sources)


def _all_paths(value: Any, prefix: Path_) -> list[Path_]:
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _all_paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _all_paths(v, prefix + (i,))
    return out
