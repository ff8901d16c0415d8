"""YAML files with their line maps, ``--set`` overrides, and errors that name the file, the line and the key.

``read`` parses a file with ``safe_load`` and records the line of every key; a :class:`Source` turns a
path inside the data (a pydantic error's location, a :class:`~gcpi._fields.ConfigKeyError`'s key)
into a :class:`ConfigError` at the override that set it or at the nearest line of the file.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails, to_jsonable_python

from gcpi._fields import ConfigKeyError

Loc = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)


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


def read(path: str | os.PathLike[str], display: str | None = None) -> tuple[Any, dict[Loc, int], str]:
    """(data, key lines, file name) of a YAML file; an empty file is ``{}``."""
    file = display or str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(file, None, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(file, None, "", getattr(exc, "strerror", None) or str(exc)) from None
    try:
        data = yaml.safe_load(text)
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark else None
        raise ConfigError(file, line, "", f"YAML syntax error: {problem}") from None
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
        return path, yaml.safe_load(raw)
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
    """Safe dumper writing lists in flow style (``hidden: [256, 256]``)."""


_Dumper.add_representer(
    list, lambda dumper, value: dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=True))


def dump(data: Any) -> str:
    """``data`` as block YAML with flow-style lists, keys in their order."""
    return yaml.dump(to_jsonable_python(data), Dumper=_Dumper, sort_keys=False, width=10**9)
