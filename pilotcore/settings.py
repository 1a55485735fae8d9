"""Parsing of ``params.yaml`` sections into frozen dataclasses; imports nothing from pilotcore but its errors.

Every problem is one :class:`ConfigError` whose message starts with the dotted key: an unknown key (with a
did-you-mean), a wrong type, a value out of range. A section's dataclass may define ``validate(where)`` for
the checks that involve more than one field.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from pilotcore.errors import ConfigError

T = TypeVar("T")


def unknown_key_error(where: str, key: object, known: list[str]) -> ConfigError:
    hint = difflib.get_close_matches(str(key), known, n=1)
    did_you_mean = f" (did you mean '{hint[0]}'?)" if hint else ""
    return ConfigError(f"{where}.{key}: unknown key{did_you_mean}; known: {', '.join(sorted(known))}")


def _check_number(path: str, value: Any, kind: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{path}: expected a number, got {type(value).__name__} {value!r}")
    if kind is int:
        if not float(value).is_integer():
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(value)
    if not math.isfinite(value):
        raise ConfigError(f"{path}: must be finite, got {value!r}")
    return float(value)


def _check_value(path: str, value: Any, annotation: Any) -> Any:
    origin = typing.get_origin(annotation)
    if annotation is float or annotation is int:
        return _check_number(path, value, annotation)
    if annotation is str:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{path}: expected a non-empty string, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if origin is tuple:
        (item,) = {a for a in typing.get_args(annotation) if a is not Ellipsis}
        if not isinstance(value, list | tuple) or not value:
            raise ConfigError(f"{path}: expected a non-empty list, got {value!r}")
        return tuple(_check_value(f"{path}[{i}]", v, item) for i, v in enumerate(value))
    if dataclasses.is_dataclass(annotation):
        return from_mapping(typing.cast(type, annotation), value, path)
    if origin in (types.UnionType, typing.Union):
        raise TypeError(f"{path}: unions are not supported in config sections")
    raise TypeError(f"{path}: unsupported annotation {annotation!r}")


def from_mapping(cls: type[T], mapping: Any, where: str) -> T:
    """Build dataclass ``cls`` from a partial mapping; defaults fill the rest; every key is checked."""
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(mapping).__name__} {mapping!r}")
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")]  # type: ignore[arg-type]
    values = {}
    for key, value in mapping.items():
        if key not in known:
            raise unknown_key_error(where, key, known)
        values[key] = _check_value(f"{where}.{key}", value, hints[key])
    instance = cls(**values)
    validate = getattr(instance, "validate", None)
    if validate is not None:
        validate(where)
    return instance
