"""Layered YAML loading: ``extends`` chains, deep merge, ``--set`` overrides, source positions.

Layers, lowest first: the files an ``extends:`` key names (recursively, relative to the file),
then the file itself, then ``--set a.b=value`` overrides (values parsed as YAML). Mappings merge
key by key; lists and scalars replace; a mapping whose ``type`` changes replaces the old one
(so options of the previous plugin do not linger). Every value remembers where it was set, so
validation errors can point at ``file:line:column``.

Reading is bounded, so no file can hang or exhaust a run: a config (and every file ``extends``
names) must be a regular file of at most :data:`MAX_CONFIG_BYTES`, UTF-8 text holding a
non-empty mapping; at most :data:`MAX_ALIASES` YAML aliases, :data:`MAX_NODES` values after
alias expansion and :data:`MAX_DEPTH` nesting levels. Each violation is one ConfigError line.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from octosplat.core.errors import ConfigError

Path_ = tuple[Any, ...]

MAX_CONFIG_BYTES = 1 << 20
"""Largest config file read, bytes (1 MiB; shipped configs are a few KiB)."""
MAX_ALIASES = 256
"""Most YAML aliases (``*name``) in one file."""
MAX_NODES = 100_000
"""Most YAML values in one file once aliases are expanded (stops alias "bombs")."""
MAX_DEPTH = 64
"""Deepest nesting of mappings and lists in one file."""
MAX_FILES = 64
"""Most files one config may read through its ``extends`` chain (each file read counts)."""


class _BoundedLoader(yaml.SafeLoader):
    """A safe loader that refuses more than :data:`MAX_ALIASES` aliases while composing."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:  # noqa: D102
        if self.check_event(yaml.AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(
                    None, None, f"more than {MAX_ALIASES} aliases (*name) in one file", mark
                )
        return super().compose_node(parent, index)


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


def _node_to_python(
    node: yaml.Node, file: str, path: Path_, sources: dict[Path_, Source], budget: list[int] | None = None
) -> Any:
    """Convert a composed YAML node, recording the start mark of every value.

    ``budget`` is a one-element list holding how many more values may be converted (shared by
    the whole walk, so expanded aliases count every time they are used).

    Raises:
        ConfigError: beyond :data:`MAX_NODES` values or :data:`MAX_DEPTH` levels.
    """
    budget = [MAX_NODES] if budget is None else budget
    budget[0] -= 1
    where = f"{file}:{node.start_mark.line + 1}:{node.start_mark.column + 1}"
    if budget[0] < 0:
        raise ConfigError([f"{where}: more than {MAX_NODES} values once aliases are expanded"])
    if len(path) > MAX_DEPTH:
        raise ConfigError([f"{where}: nested deeper than {MAX_DEPTH} levels"])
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
            out[key] = _node_to_python(value_node, file, path + (key,), sources, budget)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_node_to_python(v, file, path + (i,), sources, budget) for i, v in enumerate(node.value)]
    return _scalar(node)


def _scalar(node: yaml.Node) -> Any:
    """Construct a scalar (or a key) exactly as ``yaml.safe_load`` would."""
    return yaml.constructor.SafeConstructor().construct_object(node, deep=True)


def _expanded_size(node: yaml.Node, memo: dict[int, int], depth: int = 0) -> int:
    """How many values ``node`` stands for once every alias is expanded (linear in the node graph)."""
    key = id(node)
    if key in memo:
        return memo[key]
    if depth > MAX_DEPTH:
        return MAX_NODES + 1
    memo[key] = MAX_NODES + 1  # a node inside itself (recursive alias) is too big
    n = 1
    if isinstance(node, yaml.MappingNode):
        children = [c for pair in node.value for c in pair]
    elif isinstance(node, yaml.SequenceNode):
        children = node.value
    else:
        children = []
    for child in children:
        n += _expanded_size(child, memo, depth + 1)
        if n > MAX_NODES:
            break
    memo[key] = n
    return n


def read_config_text(path: str | Path) -> str:
    """The text of config file ``path``, read with bounds.

    Raises:
        ConfigError: one line naming the file when it is missing or unreadable, not a regular
            file (a device, a pipe, a folder), larger than :data:`MAX_CONFIG_BYTES`, binary
            (holds NUL bytes) or not UTF-8.
    """
    file = str(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise ConfigError([f"{file}: cannot read config: {e.strerror or e}"]) from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError([f"{file}: not a regular file (a config must be a YAML file)"])
    if st.st_size > MAX_CONFIG_BYTES:
        raise ConfigError([f"{file}: {st.st_size} bytes, more than the {MAX_CONFIG_BYTES} a config may have"])
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as e:
        raise ConfigError([f"{file}: cannot read config: {e.strerror or e}"]) from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError([f"{file}: more than the {MAX_CONFIG_BYTES} bytes a config may have"])
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError([f"{file}: a binary file (NUL byte at offset {nul}), not YAML text"])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            [f"{file}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); save it as UTF-8"]
        ) from None


def read_yaml(path: Path) -> tuple[dict[str, Any], dict[Path_, Source]]:
    """Parse one YAML mapping with positions.

    Raises:
        ConfigError: ``file:line:col: YAML syntax error ...``, for any problem
            :func:`read_config_text` names, beyond the alias, size and depth bounds, or when the
            file is empty or its top level is not a mapping.
    """
    file = str(path)
    text = read_config_text(path)
    loader = None
    try:
        loader = _BoundedLoader(text)
        node = loader.get_single_node()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"{file}:{mark.line + 1}:{mark.column + 1}" if mark else file
        problem = " ".join(p for p in (e.context, e.problem) if p)
        raise ConfigError([f"{where}: YAML syntax error: {problem}"]) from None
    except yaml.YAMLError as e:
        raise ConfigError([f"{file}: YAML error: {' '.join(str(e).split())}"]) from None
    except RecursionError:
        raise ConfigError([f"{file}: nested deeper than {MAX_DEPTH} levels"]) from None
    finally:
        if loader is not None:
            loader.dispose()
    if node is None or (isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null"):
        raise ConfigError([f"{file}: the config is empty; it must be a mapping of sections (scene:, ...)"])
    if _expanded_size(node, {}) > MAX_NODES:
        raise ConfigError(
            [f"{file}: more than {MAX_NODES} values once aliases are expanded (a YAML alias bomb?)"]
        )
    sources: dict[Path_, Source] = {}
    data = _node_to_python(node, file, (), sources)
    if not isinstance(data, dict):
        raise ConfigError(
            [f"{file}:1:1: the top level must be a mapping of sections, got {type(data).__name__}"]
        )
    if not data:
        raise ConfigError([f"{file}:1:1: the config is an empty mapping; it must set at least one section"])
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


def load_layers(path: str | Path, _chain: tuple[Path, ...] = (), _reads: list[int] | None = None) -> Layered:
    """Read ``path`` and everything its ``extends`` key names, merged lowest first.

    Raises:
        ConfigError: for a cycle, a missing parent, more than :data:`MAX_FILES` file reads, or
            any problem :func:`read_yaml` reports.
    """
    path = Path(path)
    resolved = path.resolve()
    if resolved in _chain:
        cycle = " -> ".join(str(p) for p in _chain + (resolved,))
        raise ConfigError([f"{path}: 'extends' forms a cycle: {cycle}"])
    _reads = [0] if _reads is None else _reads
    _reads[0] += 1
    if _reads[0] > MAX_FILES:
        raise ConfigError([f"{path}: 'extends' reads more than {MAX_FILES} files"])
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
            sub = load_layers(parent, _chain + (resolved,), _reads)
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
    if not raw.strip():
        return parts, ""
    loader = None
    try:
        loader = _BoundedLoader(raw)
        node = loader.get_single_node()
        if node is not None and _expanded_size(node, {}) > MAX_NODES:
            raise ConfigError([f"--set {text}: more than {MAX_NODES} values once aliases are expanded"])
        value = None if node is None else loader.construct_document(node)
    except (yaml.YAMLError, RecursionError) as e:
        problem = " ".join(str(e).split()) if isinstance(e, yaml.YAMLError) else "nested too deeply"
        raise ConfigError([f"--set {text}: the value is not valid YAML: {problem}"]) from None
    finally:
        if loader is not None:
            loader.dispose()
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
