"""Mapping -> frozen dataclass, checked field by field: the generic half of the config.

A config section is a dataclass whose fields say their type (numbers, strings, booleans,
Literals, fixed tuples, optional values, nested sections) and, through num(), a numeric range.
build() checks a mapping (from YAML, or a run directory's config.yaml) against it and raises
ConfigError with one line naming the file, the key path, the rule and the offending value.
Pure: no file reading (rover_hil/yaml_files.py), no knowledge of any section.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import field
from typing import Any, Literal


class ConfigError(Exception):
    """A configuration problem, already phrased as the one line the user sees."""


def num(default: Any = dataclasses.MISSING, **rule: Any) -> Any:
    """A dataclass field with a numeric range rule: gt, ge, lt, le."""
    if default is dataclasses.MISSING:
        return field(metadata={"rule": rule})
    return field(default=default, metadata={"rule": rule})


def describe(value: Any) -> str:
    """A value as an error message shows it."""
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return str(value)


def _type_name(tp: Any) -> str:
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def build(cls: type, data: Any, file: str, path: str = "") -> Any:
    """Validate `data` (from YAML) against dataclass `cls`; raise ConfigError on the first fault."""
    prefix = f"{file}: {path}: " if path else f"{file}: "
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix}must be a mapping (got {describe(data)})")
    hints, fields = _fields_of(cls)
    for key in data:
        if key not in fields:
            where = f"{path}.{key}" if path else str(key)
            raise ConfigError(f"{file}: {where}: unknown key")
    kwargs = {}
    for name, f in fields.items():
        where = f"{path}.{name}" if path else name
        if name not in data:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise ConfigError(f"{file}: {where}: missing key")
        kwargs[name] = _value(hints[name], data[name], file, where, f.metadata.get("rule", {}))
    return cls(**kwargs)


@functools.cache
def _fields_of(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field]]:
    """A section's resolved field types and its init fields. Cached: resolving the string
    annotations (`from __future__ import annotations`) compiles each one, about a third of
    a config load, and a section class never changes while the program runs."""
    hints = typing.get_type_hints(cls)
    return hints, {f.name: f for f in dataclasses.fields(cls) if f.init}


def _value(tp: Any, value: Any, file: str, where: str, rule: dict[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _value(inner[0], value, file, where, rule)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, file, where)
    if origin is Literal:
        if value not in args:
            allowed = ", ".join(str(a) for a in args)
            raise ConfigError(f"{file}: {where}: must be one of {allowed} (got {describe(value)})")
        return value
    if origin is tuple:
        if not isinstance(value, list) or len(value) != len(args):
            raise ConfigError(
                f"{file}: {where}: must be a list of {len(args)} (got {describe(value)})"
            )
        return tuple(
            _value(a, v, file, f"{where}[{i}]", rule)
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{file}: {where}: must be a mapping (got {describe(value)})")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{file}: {where}: must be a string (got {describe(value)})")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{file}: {where}: must be true or false (got {describe(value)})")
        return value
    if tp in (int, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if tp is int and ok and isinstance(value, float):
            ok = value.is_integer()
        if not ok:
            raise ConfigError(f"{file}: {where}: must be {_type_name(tp)} (got {describe(value)})")
        if not math.isfinite(value):
            raise ConfigError(f"{file}: {where}: must be finite (got {value})")
        value = tp(value)
        _check_range(value, rule, file, where)
        return value
    raise TypeError(f"unsupported config type {tp!r}")  # a bug in this module, not user input


_RULES = {
    "gt": (lambda v, b: v > b, ">"),
    "ge": (lambda v, b: v >= b, ">="),
    "lt": (lambda v, b: v < b, "<"),
    "le": (lambda v, b: v <= b, "<="),
}


def _check_range(value: float, rule: dict[str, Any], file: str, where: str) -> None:
    for key, bound in rule.items():
        test, sym = _RULES[key]
        if not test(value, bound):
            raise ConfigError(f"{file}: {where}: must be {sym} {bound:g} (got {value:g})")
