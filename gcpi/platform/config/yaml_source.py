"""YAML files with their line maps, ``--set`` overrides, and errors that name the file, the line and the key.

``read`` parses a file with a safe loader and records the line of every key; a :class:`Source` turns a
path inside the data (a pydantic error's location, a :class:`~gcpi._fields.ConfigKeyError`'s key)
into a :class:`ConfigError` at the override that set it or at the nearest line of the file.

The loader is PyYAML's safe loader with limits, each a located error before anything is built: a file
of at most ``MAX_FILE_BYTES``, nesting at most ``MAX_DEPTH`` deep, no alias inside its own anchor (a
recursive alias) and at most ``MAX_NODES`` nodes with every alias expanded (an alias bomb). It reads
``3e-4`` (no dot) as the float YAML 1.2 says it is, where YAML 1.1 reads a string.
"""

from __future__ import annotations

import dataclasses
import os
import re
import typing
from collections.abc import Iterable, Sequence
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails, to_jsonable_python

from gcpi._fields import ConfigKeyError

Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)

MAX_FILE_BYTES = 1 << 20
"""The largest config file (the shipped ones are under 2 KB)."""

MAX_DEPTH = 32
"""The deepest nesting of mappings and lists (a sweep's grid of hidden sizes is 6 deep)."""

MAX_NODES = 100_000
"""The most YAML nodes of one document, every alias expanded."""


class ConfigError(Exception):
    """A bad config, located: ``str(err)`` is one line, ``file:line: key: message``."""

    def __init__(self, file: str, line: int | None, key: str, message: str) -> None:
        super().__init__(file, line, key, message)
        self.file, self.line, self.key, self.message = file, line, key, " ".join(message.split())

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


@dataclasses.dataclass
class Source:
    """Where a model's data came from: the file, each key's line, and the ``--set`` overrides."""

    file: str
    lines: dict[Loc, int]
    prefix: Loc = ()  # the data's path inside the file (an inline experiment: ("experiment",))
    overrides: dict[Loc, str] = dataclasses.field(default_factory=dict)

    def error(self, loc: Loc, message: str) -> ConfigError:
        """A ConfigError at ``loc`` (relative to the data): at its override, else its nearest line."""
        for path, text in sorted(self.overrides.items(), key=lambda item: -len(item[0])):
            if overlap(path, loc):
                return ConfigError("--set", None, text, message)
        full = self.prefix + loc
        line = next((self.lines[full[:n]] for n in range(len(full), -1, -1) if full[:n] in self.lines), None)
        return ConfigError(self.file, line, ".".join(map(str, full)), message)


def overlap(a: Loc, b: Loc) -> bool:
    """Whether one non-empty path lies inside the other."""
    n = min(len(a), len(b))
    return n > 0 and a[:n] == b[:n]


# -- reading --------------------------------------------------------------------------------------


class YAMLLimitError(yaml.YAMLError):
    """A document over one of the loader's limits, at ``mark``, below the keys ``path``."""

    def __init__(self, message: str, mark: yaml.Mark | None, path: Loc) -> None:
        super().__init__(message)
        self.message, self.mark, self.path = message, mark, path


class Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with bounded depth and expanded size, no recursive alias, YAML 1.2 floats."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._path: list[str | int] = []
        self._depth = 0
        self._open_anchors: set[str] = set()
        self._sizes: dict[int, int] = {}  # id(node) -> its node count, aliases expanded

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        """PyYAML's ``compose_node``, checked: depth, recursive aliases and expanded size."""
        label = index.value if isinstance(index, yaml.ScalarNode) else index  # None: a mapping key
        if label is not None:
            self._path.append(label)
        self._depth += 1
        try:
            event = self.peek_event()
            if self._depth > MAX_DEPTH:
                raise self._limit(f"YAML nested deeper than {MAX_DEPTH} levels", event)
            anchor = event.anchor
            if isinstance(event, yaml.AliasEvent):
                anchor = None
                if event.anchor in self._open_anchors:
                    raise self._limit(f"recursive YAML alias *{event.anchor} (inside its own anchor)", event)
            elif anchor is not None:
                self._open_anchors.add(anchor)
            try:
                node = super().compose_node(parent, index)
            finally:
                self._open_anchors.discard(anchor)
            if self._expanded(node) > MAX_NODES:
                raise self._limit(f"more than {MAX_NODES} YAML nodes with aliases expanded (an alias bomb?)", event)
            return node
        finally:
            self._depth -= 1
            if label is not None:
                self._path.pop()

    def _expanded(self, node: yaml.Node) -> int:
        """``node``'s count of nodes with its aliases expanded (its children are counted already)."""
        size = self._sizes.get(id(node))
        if size is None:
            if isinstance(node, yaml.SequenceNode):
                children = node.value
            elif isinstance(node, yaml.MappingNode):
                children = [part for pair in node.value for part in pair]
            else:
                children = []
            size = 1 + sum(self._sizes.get(id(child)) or self._expanded(child) for child in children)
            self._sizes[id(node)] = size
        return size

    def _limit(self, message: str, event: yaml.Event) -> YAMLLimitError:
        return YAMLLimitError(message, event.start_mark, tuple(self._path))


YAML12_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
"""YAML 1.2 floats with an exponent: 3e-4 and 1E+3 as well as 1.5e-3 (YAML 1.1 wants a dot)."""

Loader.add_implicit_resolver("tag:yaml.org,2002:float", YAML12_FLOAT, list("-+0123456789"))


def load_node(text: str) -> tuple[Any, yaml.Node | None]:
    """(data, node graph) of the one YAML document in ``text``, loaded safely within the limits.

    The limits are checked while the node graph is composed, before any data is constructed; a
    document over one raises :class:`YAMLLimitError`, bad YAML another ``yaml.YAMLError``.
    """
    if len(text) > MAX_FILE_BYTES:
        raise YAMLLimitError(f"YAML text longer than {MAX_FILE_BYTES} characters", None, ())
    loader = Loader(text)
    try:
        node = loader.get_single_node()
        return (None if node is None else loader.construct_document(node)), node
    finally:
        loader.dispose()


def load_text(text: str) -> Any:
    """The data of the one YAML document in ``text`` (see :func:`load_node`)."""
    return load_node(text)[0]


def yaml_problem(exc: yaml.YAMLError) -> tuple[int | None, str, str]:
    """(line, dotted key, message) of a YAML error."""
    if isinstance(exc, YAMLLimitError):
        return (exc.mark.line + 1 if exc.mark else None), ".".join(map(str, exc.path)), exc.message
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    return (mark.line + 1 if mark else None), "", f"YAML syntax error: {problem}"


def read(path: str | os.PathLike[str], display: str | None = None) -> tuple[Any, dict[Loc, int], str]:
    """(data, key lines, file name) of a YAML file; an empty file is ``{}``."""
    file = display or str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(file, None, "", "no such file") from None
    except OSError as exc:
        raise ConfigError(file, None, "", exc.strerror or str(exc)) from None
    if len(raw) > MAX_FILE_BYTES:
        line = raw[:MAX_FILE_BYTES].count(b"\n") + 1
        raise ConfigError(file, line, "", f"file too large: a config file has at most {MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(file, raw[: exc.start].count(b"\n") + 1, "", f"not UTF-8: {exc.reason}") from None
    try:
        data, node = load_node(text)
    except yaml.YAMLError as exc:
        line, key, message = yaml_problem(exc)
        raise ConfigError(file, line, key, message) from None
    lines: dict[Loc, int] = {(): 1}
    _record_lines(node, (), lines, file)
    return ({} if data is None else data), lines, file


def read_mapping(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[Loc, int], str]:
    """``read``, requiring a mapping at the top level."""
    data, lines, file = read(path)
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise ConfigError(file, 1, "", f"expected a mapping of keys at the top level, not {kind}")
    return data, lines, file


def _record_lines(node: yaml.Node | None, path: Loc, lines: dict[Loc, int], file: str) -> None:
    """Record the 1-based start line of every mapping key and list item below ``node``."""
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode):
                here = (*path, key.value)
                line = key.start_mark.line + 1
                if here in lines:
                    raise ConfigError(file, line, ".".join(map(str, here)), "duplicate key")
                lines[here] = line
                _record_lines(value, here, lines, file)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines[(*path, i)] = item.start_mark.line + 1
            _record_lines(item, (*path, i), lines, file)


# -- pydantic errors as located messages ----------------------------------------------------------


def error_loc(err: ErrorDetails) -> Loc:
    """The error's path, extended by a ``ConfigKeyError``'s own key."""
    error = err.get("ctx", {}).get("error")
    return tuple(err["loc"]) + (error.key if isinstance(error, ConfigKeyError) else ())


def model_at(model: Any, path: Loc) -> type[BaseModel] | None:
    """The model class at ``path`` below ``model`` (through fields and dict values), if any."""
    for part in path:
        if isinstance(model, type) and issubclass(model, BaseModel) and part in model.model_fields:
            model = model.model_fields[part].annotation
        elif typing.get_origin(model) is dict:
            model = typing.get_args(model)[1]
        else:
            return None
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def error_message(err: ErrorDetails, model: type[BaseModel], loc: Loc) -> str:
    """A concise message for one pydantic error."""
    if err["type"] == "extra_forbidden":
        parent = model_at(model, loc[:-1])
        return f"unknown key (expected one of: {', '.join(parent.model_fields) if parent else ''})"
    if err["type"] == "missing":
        return "required key missing"
    error = err.get("ctx", {}).get("error")
    if isinstance(error, Exception):
        return str(error)
    value = err.get("input")
    got = f" (got {value!r})" if value is None or isinstance(value, (str, int, float)) else ""
    return err["msg"] + got


def validate(model: type[M], data: Any, src: Source) -> M:
    """``model`` validated from ``data``; the first error raised as a located ConfigError."""
    if not isinstance(data, dict):
        raise src.error((), f"expected a mapping of keys, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = error_loc(err)
        raise src.error(loc, error_message(err, model, loc)) from None


# -- overrides ------------------------------------------------------------------------------------


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """``a.b=c`` -> (("a", "b"), safe_load("c"))."""
    key, sep, raw = text.partition("=")
    path = tuple(key.strip().split("."))
    if not sep or not all(path):
        raise ConfigError("--set", None, text, "expected KEY=VALUE, a dotted KEY, e.g. tqc.batch_size=256")
    try:
        return path, load_text(raw)
    except YAMLLimitError as exc:
        raise ConfigError("--set", None, text, f"bad value: {exc.message}") from None
    except yaml.YAMLError as exc:
        raise ConfigError("--set", None, text, f"bad value: {getattr(exc, 'problem', None) or exc}") from None


def set_path(data: dict[str, Any], path: Sequence[str], value: Any) -> None:
    """``data[path[0]][path[1]]... = value``, creating mappings on the way."""
    for part in path[:-1]:
        data = data.setdefault(part, {})
    data[path[-1]] = value


def apply_overrides(data: dict[str, Any], overrides: Iterable[tuple[str, tuple[str, ...], Any]]) -> dict[Loc, str]:
    """Apply (text, path, value) overrides in order; returns path -> text of the ones in effect."""
    applied: dict[Loc, str] = {}
    for text, path, value in overrides:
        node: Any = data
        for i, part in enumerate(path[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError("--set", None, text, f"{'.'.join(path[: i + 1])} is not a mapping")
        node[path[-1]] = value
        applied = {p: t for p, t in applied.items() if p[: len(path)] != path} | {path: text}
    return applied


# -- writing --------------------------------------------------------------------------------------


class _Dumper(yaml.SafeDumper):
    """Safe dumper writing lists in flow style (``hidden: [256, 256]``); quotes a string like ``1e5``,
    which the :class:`Loader` reads as a float."""


_Dumper.add_implicit_resolver("tag:yaml.org,2002:float", YAML12_FLOAT, list("-+0123456789"))

_Dumper.add_representer(
    list, lambda dumper, value: dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=True))


def dump(data: Any) -> str:
    """``data`` as block YAML with flow-style lists, keys in their order."""
    return yaml.dump(to_jsonable_python(data), Dumper=_Dumper, sort_keys=False, width=10**9)
