"""Layered YAML loading: ``extends`` chains, deep merge, ``--set`` overrides, source positions.

Layers, lowest first: the files an ``extends:`` key names (recursively, relative to the file),
then the file itself, then ``--set a.b=value`` overrides (values parsed as YAML; all of them form
one layer, so their order does not matter unless two set the same key). Mappings merge key by
key; lists and scalars replace. A mapping whose ``type`` changes (a plugin section switched to
another plugin) starts afresh, and what it held before is kept aside in :attr:`Layered.carried`:
validation (:mod:`octosplat.config.pipeline`) restores the fields the new plugin also has and
drops the others with a warning naming them. Every value remembers where it was set, so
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
class Carried:
    """What a mapping held before a later layer changed its ``type``.

    Attributes:
        from_type: the ``type`` it had (None when it had none: the default plugin's).
        data: its keys other than ``type`` (and what it carried from earlier changes).
        sources: the source of every key path in ``data`` (absolute paths).
        changed_at: where the new ``type`` was set.
    """

    from_type: Any
    data: dict[str, Any]
    sources: dict[Path_, Source]
    changed_at: Source | None


@dataclass
class Layered:
    """Merged config data plus the source of every key path.

    Attributes:
        data: the merged values.
        sources: key path -> where it was set.
        files: the files read, lowest layer first.
        carried: key path of a mapping whose ``type`` a layer changed -> what it held before.
    """

    data: dict[str, Any] = field(default_factory=dict)
    sources: dict[Path_, Source] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    carried: dict[Path_, Carried] = field(default_factory=dict)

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
    """Deep-merge ``data`` (with its ``sources``) into ``base`` at ``prefix``, in place.

    A mapping whose ``type`` differs from the one in ``base`` replaces it; the replaced keys are
    recorded in ``base.carried`` (see the module docstring).
    """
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
        if isinstance(value, dict) and isinstance(old, dict):
            _carry(base, path, old, sources.get(path + ("type",)))
        else:
            _drop_carried(base, path)
        _drop_sources(base.sources, path)
        target[key] = _copy(value)
        for p, s in sources.items():
            if p[: len(path)] == path:
                base.sources[p] = s


def _carry(base: Layered, path: Path_, old: dict[str, Any], changed_at: Source | None) -> None:
    """Keep what the mapping at ``path`` held (and carried) before its ``type`` changes."""
    data: dict[str, Any] = {}
    kept: dict[Path_, Source] = {}
    for p in sorted((p for p in base.carried if p[: len(path)] == path), key=len):
        earlier = base.carried.pop(p)
        node = data
        for k in p[len(path) :]:
            node = node.setdefault(k, {})
        _deep_update(node, earlier.data)
        kept.update(earlier.sources)
    _deep_update(data, {k: v for k, v in old.items() if k != "type"})
    kept.update({p: s for p, s in base.sources.items() if p[: len(path)] == path and p != path})
    kept.pop(path + ("type",), None)
    base.carried[path] = Carried(old.get("type"), _copy(data), kept, changed_at)


def _drop_carried(base: Layered, path: Path_) -> None:
    for p in [p for p in base.carried if p[: len(path)] == path]:
        del base.carried[p]


def _deep_update(target: dict[str, Any], update: dict[str, Any]) -> None:
    """Merge ``update`` into ``target`` key by key (mappings recursively, the rest replaced)."""
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            _deep_update(target[key], value)
        else:
            target[key] = _copy(value)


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

    Every file is one layer, applied in order (a parent's parents before the parent), so a
    ``type`` change in any file carries over what every lower file set.

    Raises:
        ConfigError: for a cycle, a missing parent, more than :data:`MAX_FILES` file reads, or
            any problem :func:`read_yaml` reports.
    """
    layered = Layered()
    for file, data, sources in _read_layers(Path(path), _chain, [0] if _reads is None else _reads):
        merge(layered, data, sources)
        layered.files.append(file)
    return layered


def _read_layers(
    path: Path, _chain: tuple[Path, ...], _reads: list[int]
) -> list[tuple[str, dict[str, Any], dict[Path_, Source]]]:
    """``(file, data, sources)`` of ``path`` and of every file its ``extends`` names, lowest first."""
    resolved = path.resolve()
    if resolved in _chain:
        cycle = " -> ".join(str(p) for p in _chain + (resolved,))
        raise ConfigError([f"{path}: 'extends' forms a cycle: {cycle}"])
    _reads[0] += 1
    if _reads[0] > MAX_FILES:
        raise ConfigError([f"{path}: 'extends' reads more than {MAX_FILES} files"])
    data, sources = read_yaml(path)
    parents = data.pop("extends", None)
    sources.pop(("extends",), None)
    layers: list[tuple[str, dict[str, Any], dict[Path_, Source]]] = []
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
            layers += _read_layers(parent, _chain + (resolved,), _reads)
    layers.append((str(path), data, sources))
    return layers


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
    """Apply ``--set`` overrides as one layer on top of ``layered``, each value recorded with
    its own override as source.

    The overrides are first combined (a later one wins where two set the same key), then
    merged once, so ``--set backbone.type=X --set backbone.iterations=7`` and the reverse
    order give the same config.
    """
    data: dict[str, Any] = {}
    sources: dict[Path_, Source] = {}
    for text in overrides:
        parts, value = parse_override(text)
        src = Source(f"--set {text}")
        node = data
        for n, key in enumerate(parts[:-1]):
            if not isinstance(node.get(key), dict):
                node[key] = {}
                _drop_sources(sources, tuple(parts[: n + 1]))
            node = node[key]
        if isinstance(value, dict) and isinstance(node.get(parts[-1]), dict):
            _deep_update(node[parts[-1]], value)
        else:
            node[parts[-1]] = _copy(value)
            _drop_sources(sources, tuple(parts))
        for n in range(1, len(parts) + 1):
            sources[tuple(parts[:n])] = src
        for p in _all_paths(value, tuple(parts)):
            sources[p] = src
    if data:
        merge(layered, data, sources)


def _all_paths(value: Any, prefix: Path_) -> list[Path_]:
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _all_paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _all_paths(v, prefix + (i,))
    return out
