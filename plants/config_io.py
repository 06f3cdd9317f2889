"""Validation and TOML loading shared by every frozen configuration dataclass.

A configuration field declares its admissible range in its metadata::

    stiffness: float = field(default=0.12, metadata=bounds(1e-4, 10.0))

and the dataclass calls :func:`validate_fields` from ``__post_init__``. Errors
name the field by its dotted TOML path, say what was expected and what came.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from tdcr.plants.files import require_file

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key that cannot be accepted."""


def bounds(lo: float | None = None, hi: float | None = None, *, unit: str = "") -> dict:
    """Metadata for a numeric field admissible in the closed range [lo, hi]."""
    return {"range": (lo, hi), "unit": unit}


def _check_value(path: str, value: Any, expected_type: Any, meta: dict) -> None:
    if expected_type is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return
    if expected_type is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return
    if expected_type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
    elif expected_type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
    elif typing.get_origin(expected_type) is tuple:
        if not isinstance(value, tuple) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
        ):
            raise ConfigError(f"{path}: expected a list of finite numbers, got {value!r}")
        args = typing.get_args(expected_type)
        if args and args[-1] is not Ellipsis and len(args) != len(value):
            raise ConfigError(f"{path}: expected {len(args)} numbers, got {len(value)}")
    lo, hi = meta.get("range", (None, None))
    unit = meta.get("unit", "")
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
                raise ConfigError(f"{path}: expected a value in {rng} {unit}".rstrip() + f", got {v!r}")


def validate_fields(obj: Any, prefix: str = "") -> None:
    """Check every field of a dataclass instance against its type and range."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            continue  # nested sections validate themselves
        _check_value(f"{prefix}{f.name}", value, hints[f.name], dict(f.metadata))


def from_mapping(cls: type[T], data: dict, prefix: str = "") -> T:
    """Build a (possibly nested) frozen dataclass from a mapping.

    Unknown keys raise :class:`ConfigError` naming the dotted path, so a typo
    never silently falls back to a default.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key; expected one of {', '.join(sorted(names))}"
        )
    kwargs = {}
    for name, value in data.items():
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kwargs[name] = from_mapping(typ, value, f"{prefix}{name}.")
        elif typing.get_origin(typ) is tuple and isinstance(value, list):
            kwargs[name] = tuple(value)
        elif typ is float and isinstance(value, int) and not isinstance(value, bool):
            kwargs[name] = float(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as err:
        if prefix and not str(err).startswith(prefix):
            raise ConfigError(f"{prefix}{err}") from None
        raise


def to_mapping(obj: Any) -> dict:
    """The inverse of :func:`from_mapping`: nested plain dicts and lists."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_mapping(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def load_toml(cls: type[T], path: str | Path) -> T:
    """Load a configuration dataclass from a TOML file (errors name the file)."""
    try:
        path = require_file(path, "config", "a TOML file")
    except FileNotFoundError as err:
        raise ConfigError(str(err)) from None
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: expected UTF-8 TOML text, got bytes that are not UTF-8 ({err.reason} at byte "
                          f"{err.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: expected valid TOML, got a syntax error: {err}") from None
    try:
        return from_mapping(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def dump_toml(obj: Any) -> str:
    """Serialize a configuration dataclass as TOML (flat scalars first, then tables)."""

    def fmt(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return repr(v)

    def emit(d: dict, header: str, lines: list[str]) -> None:
        tables = {k: v for k, v in d.items() if isinstance(v, dict)}
        if header:
            lines.append(f"[{header}]")
        for k, v in d.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {fmt(v)}")
        lines.append("")
        for k, v in tables.items():
            emit(v, f"{header}.{k}" if header else k, lines)

    lines: list[str] = []
    emit(to_mapping(obj), "", lines)
    return "\n".join(lines)
