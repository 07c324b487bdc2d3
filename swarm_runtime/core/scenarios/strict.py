"""Strict construction of frozen dataclasses from plain data (a TOML file's tables): an
unknown key, a missing field or a value of the wrong type fails with a ``ScenarioError``
that names the field and says what was expected. No coercion: an integer is not taken
for a boolean, nor a string for a number."""

from __future__ import annotations

import dataclasses
import math
import types
import typing

from ..errors import ScenarioError


def build(cls, data, path: str, root: str | None = None, places: dict | None = None):
    """Construct dataclass ``cls`` from ``data``, strictly: no unknown keys, exact types.

    ``root`` names the table of the top-level dataclass in messages, and ``places`` the
    fields of it that the file holds in another table (field -> dotted path).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"expected a table, got {type(data).__name__}",
                            path or root or cls.__name__)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ScenarioError(
            f"unknown key(s) {unknown}; the fields of {cls.__name__} are {sorted(names)}",
            path or root or cls.__name__)
    kwargs = {}
    for f in dataclasses.fields(cls):
        where = f"{path}.{f.name}" if path else (places or {}).get(f.name, f.name)
        if f.name in data:
            kwargs[f.name] = coerce(hints[f.name], data[f.name], where)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ScenarioError("is required", where)
    try:
        return cls(**kwargs)
    except ScenarioError as exc:
        if exc.field is not None and path and not exc.field.startswith(path):
            raise ScenarioError(str(exc).split(": ", 1)[-1], f"{path}.{exc.field}") from None
        raise


def coerce(hint, value, where: str):
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return coerce(option, value, where)
            except ScenarioError as exc:
                errors.append(str(exc))
        raise ScenarioError(
            f"expected {' or '.join(_kind(o) for o in options)}, got {value!r}", where)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"expected a number, got {value!r}", where)
        if not math.isfinite(value):
            raise ScenarioError(f"expected a finite number, got {value!r}", where)
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"expected an integer, got {value!r}", where)
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"expected true or false, got {value!r}", where)
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(f"expected a string, got {value!r}", where)
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ScenarioError(f"expected an array, got {value!r}", where)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], v, f"{where}[{n}]") for n, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"expected {len(args)} values, got {len(value)}", where)
        return tuple(coerce(a, v, f"{where}[{n}]") for n, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(hint):
        return build(hint, value, where)
    raise TypeError(f"schema type {hint!r} not handled")  # a bug in the schema, not in input


def _kind(hint) -> str:
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is str:
        return "a string"
    if typing.get_origin(hint) is tuple:
        return "an array"
    return getattr(hint, "__name__", str(hint))
