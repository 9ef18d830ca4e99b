"""Typed options shared by stages, and the machinery that sets them.

Every option tree (a build's, each method's) is a frozen dataclass whose fields are values or
sections (nested dataclasses). ``--set section.field=value`` changes one field and
``--config FILE`` (TOML or YAML) sets many; both go through :func:`apply_overrides`, which
checks the path, the type, the allowed values of ``Literal`` fields and the bounds a field
declares with :func:`bounded`.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Callable
from dataclasses import field
from pathlib import Path
from typing import Any, Literal, TypeVar

from visloc.errors import NotFoundError, OptionError

#: The environment variable every command (and every service worker) reads the database URL
#: from when ``--db`` is not given: a password in a URL on a command line is shown by ``ps``.
DB_ENVIRONMENT = "VISLOC_DB"


def bounded(default: Any, low: float | None = None, high: float | None = None) -> Any:
    """A dataclass field whose overrides must lie in [low, high]."""
    return field(default=default, metadata={"low": low, "high": high})


def check_bounds(options: Any, names: Callable[[str], str] = lambda name: name) -> None:
    """Refuse (OptionError) an options dataclass whose :func:`bounded` fields lie outside their
    range; ``names`` turns a field's name into the one the user typed (a CLI flag, say)."""
    for spec in dataclasses.fields(options):
        low, high = spec.metadata.get("low"), spec.metadata.get("high")
        value = getattr(options, spec.name)
        if low is None or isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if value != value or value < low or (high is not None and value > high):
            upper = "" if high is None else f", {high:g}"
            raise OptionError(f"{names(spec.name)} must lie in [{low:g}{upper}], got {value:g}")


Options = TypeVar("Options")


def apply_overrides(options: Options, assignments: list[str]) -> Options:
    """A copy of an options dataclass with ``[section.]field=value`` assignments applied.

    Values are parsed as JSON (``true``, ``0.5``, ``"brute"``; a bare word is a string) and must
    have the type of the value they replace, one of a ``Literal`` field's values, and lie in a
    bounded field's range; anything else is an :class:`OptionError` naming what is valid.
    """
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        path = key.strip().split(".")
        if not sep or not all(path):
            raise OptionError(f"--set expects section.field=value, got {_clip(assignment)!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        options = _replace_path(options, path, value, key.strip(), raw)
    return options


def option_names(options: Any, prefix: str = "") -> list[str]:
    """Every settable ``section.field`` path of an options dataclass."""
    names = []
    for f in dataclasses.fields(options):
        value = getattr(options, f.name)
        if dataclasses.is_dataclass(value):
            names.extend(option_names(value, f"{prefix}{f.name}."))
        else:
            names.append(prefix + f.name)
    return names


def _clip(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _replace_path(options: Any, path: list[str], value: Any, key: str, raw: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(options)}
    name = path[0]
    if name not in fields:
        raise OptionError(
            f"unknown option {_clip(key)!r}; choose among {', '.join(sorted(fields))}"
        )
    current = getattr(options, name)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise OptionError(f"unknown option {_clip(key)!r}: {name} has no fields")
        return dataclasses.replace(
            options, **{name: _replace_path(current, path[1:], value, key, raw)}
        )
    if dataclasses.is_dataclass(current):
        raise OptionError(f"{key!r} is a section: set one of its fields, as {key}.field=value")
    value = _checked(value, current, _field_type(type(options), name), fields[name], key, raw)
    return dataclasses.replace(options, **{name: value})


def _field_type(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _checked(
    value: Any, current: Any, hint: Any, spec: dataclasses.Field[Any], key: str, raw: str
) -> Any:
    allowed = _literal_values(hint)
    if allowed is not None:
        if value not in allowed:
            raise OptionError(
                f"option {key!r} must be one of {', '.join(map(repr, allowed))}, got {_clip(raw)!r}"
            )
        return value
    if value is None and _optional(hint):
        return None
    if current is None:  # an optional field left unset: check against its declared type
        declared = [a for a in typing.get_args(hint) if a is not type(None)]
        current = declared[0]() if declared and declared[0] in (int, float, str, bool) else value
    wrong_type = (
        isinstance(current, bool) != isinstance(value, bool)
        or (isinstance(current, int | float) and not isinstance(value, int | float))
        or (isinstance(current, int) and not isinstance(current, bool) and isinstance(value, float))
        or (isinstance(current, str) and not isinstance(value, str))
    )
    if wrong_type:
        raise OptionError(f"option {key!r} expects a value like {current!r}, got {_clip(raw)!r}")
    if isinstance(current, float):
        value = float(value)
    low, high = spec.metadata.get("low"), spec.metadata.get("high")
    if (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and (
            value != value
            or (low is not None and value < low)
            or (high is not None and value > high)
        )
    ):
        raise OptionError(
            f"option {key!r} must lie in [{low:g}, {high:g}], got {_clip(raw)}"
            if low is not None and high is not None
            else f"option {key!r} is out of range: {_clip(raw)}"
        )
    return value


def _literal_values(hint: Any) -> tuple[Any, ...] | None:
    if typing.get_origin(hint) is Literal:
        return typing.get_args(hint)
    return None


def _optional(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    return origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)


def read_config_file(path: Path) -> dict[str, Any]:
    """A TOML (``.toml``) or YAML (``.yaml``/``.yml``) option file as a nested mapping."""
    path = Path(path)
    if not path.is_file():
        raise NotFoundError(f"no config file at {path}")
    text = path.read_bytes()
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text.decode("utf-8"))
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            raise OptionError(f"{path}: a config file is .toml, .yaml or .yml")
    except OptionError:
        raise
    except Exception as exc:  # tomllib, yaml and UnicodeDecodeError all derive from it
        raise OptionError(f"{path} is not valid {path.suffix[1:]}: {_clip(str(exc), 200)}") from exc
    if not isinstance(data, dict):
        raise OptionError(f"{path} must hold a table of options at its top level")
    return data


def config_assignments(data: dict[str, Any], prefix: str = "") -> list[str]:
    """A nested option mapping as ``section.field=value`` assignments (values as JSON)."""
    assignments = []
    for key, value in data.items():
        if isinstance(value, dict):
            assignments.extend(config_assignments(value, f"{prefix}{key}."))
        else:
            assignments.append(f"{prefix}{key}={json.dumps(value)}")
    return assignments
