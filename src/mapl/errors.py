"""Errors shown to users as one clear line (the CLI catches ``MaplError`` and prints its message)."""

from __future__ import annotations

import dataclasses
from typing import Any


class MaplError(Exception):
    """A problem caused by the user's input or environment, reported without a traceback."""


class ConfigError(MaplError):
    """An invalid configuration value (unknown terrain, bad device, malformed file...)."""


def config_from_dict(cls, data, section: str):
    """``cls(**data)`` for a config dataclass, with one clear error naming an unknown key or a wrong type.

    A field whose metadata holds ``checked_by_class`` takes values of several types and is checked by ``cls``."""
    data = dict(data or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"unknown {section} config keys {sorted(unknown)}; valid: {sorted(fields)}")
    for name, value in data.items():
        if not fields[name].metadata.get("checked_by_class"):
            data[name] = typed_value(f"{section}.{name}", _default(fields[name]), value)
    return cls(**data)


def _default(f: dataclasses.Field) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None if f.default is dataclasses.MISSING else f.default


def typed_value(key: str, default: Any, value: Any) -> Any:
    """``value`` for the setting ``key`` in the type of its ``default``, else a ConfigError naming both.

    Ints pass for floats, numeric strings too (YAML reads ``5e-4`` as a string); lists pass for tuples of the
    same length. A None default takes anything: its type is not known.
    """
    if default is None:
        return value
    if isinstance(default, bool):
        ok, expected = isinstance(value, bool), "true or false"
    elif isinstance(default, int):
        ok, expected = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif isinstance(default, float):
        return _number(key, value)
    elif isinstance(default, str):
        ok, expected = isinstance(value, str), "a string"
    elif isinstance(default, tuple | list):
        return _sequence(key, default, value)
    elif isinstance(default, dict) or dataclasses.is_dataclass(default):
        ok, expected = isinstance(value, dict), "a mapping"
    else:
        return value
    if not ok:
        raise ConfigError(f"{key} must be {expected}, got {value!r}")
    return value


def _number(key: str, value: Any) -> float:
    try:
        if isinstance(value, int | float | str) and not isinstance(value, bool):
            return float(value)
    except ValueError:
        pass
    raise ConfigError(f"{key} must be a number, got {value!r}")


def _sequence(key: str, default: tuple | list, value: Any) -> tuple | list:
    fixed = isinstance(default, tuple)
    if not isinstance(value, list | tuple) or (fixed and len(value) != len(default)):
        raise ConfigError(f"{key} must be a list{f' of {len(default)}' if fixed else ''}, got {value!r}")
    items = [
        typed_value(f"{key}[{i}]", default[i if fixed else 0] if default else None, v) for i, v in enumerate(value)
    ]
    return type(default)(items)
