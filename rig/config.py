"""TOML configuration: loading and a small typed-schema validator.

Every error a user can cause is a one-line `ConfigError` that names the key, e.g.
``config plant.damper.cs: expected a number > 0, got 'abc'``.

A schema is a dict: key -> `Field` (a leaf) or key -> dict (a table). `validate` returns a
plain nested dict with every leaf present (defaults filled in) and refuses unknown keys.

Example::

    SCHEMA = {"plant": {"sample_rate_hz": Field(number(gt=0), 500.0)}}
    cfg = validate(load_toml(path), SCHEMA, prefix="config")
"""
from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import ConfigError

Check = Callable[[Any], Any]  # returns the (possibly converted) value or raises ValueError(expected)

_REQUIRED = object()


@dataclass(frozen=True)
class Field:
    """A leaf of a schema: a check (see `number`, `integer`, `choice`, `boolean`, `text`), a
    default (omit for a required key) and a one-line description (for docs)."""

    check: Check
    default: Any = _REQUIRED
    doc: str = ""

    @property
    def required(self) -> bool:
        return self.default is _REQUIRED


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing file or a syntax error is a one-line ConfigError."""
    from rig.inputs import read_text  # bounded, regular file, UTF-8 (binary content: one line)

    p = Path(path)
    text = read_text(p, "config")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {p}: TOML syntax error: {exc}") from None


def _bound_text(gt, ge, lt, le) -> str:
    parts = []
    if gt is not None:
        parts.append(f"> {gt:g}")
    if ge is not None:
        parts.append(f">= {ge:g}")
    if lt is not None:
        parts.append(f"< {lt:g}")
    if le is not None:
        parts.append(f"<= {le:g}")
    return " and ".join(parts)


def number(gt: float | None = None, ge: float | None = None, lt: float | None = None,
           le: float | None = None) -> Check:
    """A finite real number (int or float, not bool) within the given bounds; returns float."""
    bounds = _bound_text(gt, ge, lt, le)
    expected = "a number" + (f" {bounds}" if bounds else "")

    def check(value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(expected)
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(expected)
        if (gt is not None and not v > gt) or (ge is not None and not v >= ge) or (
            lt is not None and not v < lt
        ) or (le is not None and not v <= le):
            raise ValueError(expected)
        return v

    return check


def integer(gt: int | None = None, ge: int | None = None, lt: int | None = None,
            le: int | None = None) -> Check:
    """An integer within the given bounds."""
    bounds = _bound_text(gt, ge, lt, le)
    expected = "an integer" + (f" {bounds}" if bounds else "")

    def check(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(expected)
        if (gt is not None and not value > gt) or (ge is not None and not value >= ge) or (
            lt is not None and not value < lt
        ) or (le is not None and not value <= le):
            raise ValueError(expected)
        return value

    return check


def choice(options: Sequence[str]) -> Check:
    """One of the given strings."""
    expected = "one of " + ", ".join(repr(o) for o in options)

    def check(value: Any) -> str:
        if not isinstance(value, str) or value not in options:
            raise ValueError(expected)
        return value

    return check


def boolean() -> Check:
    """true or false."""

    def check(value: Any) -> bool:
        if not isinstance(value, bool):
            raise ValueError("true or false")
        return value

    return check


def text() -> Check:
    """Any string."""

    def check(value: Any) -> str:
        if not isinstance(value, str):
            raise ValueError("a string")
        return value

    return check


def validate(data: Mapping[str, Any], schema: Mapping[str, Any], prefix: str = "config") -> dict[str, Any]:
    """Check `data` against `schema`; return a nested dict with defaults filled in.

    Raises ConfigError ``"{prefix} a.b.c: expected ..., got ..."`` for a wrong value,
    ``"... : missing"`` for a required key and ``"... : unknown key"`` for a stray one.
    """
    return _validate(data, schema, prefix, ())


def _key_text(prefix: str, path: tuple[str, ...]) -> str:
    return f"{prefix} {'.'.join(path)}" if path else prefix


def _validate(data: Any, schema: Mapping[str, Any], prefix: str, path: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{_key_text(prefix, path)}: expected a table, got {data!r}")
    for key in data:
        if key not in schema:
            known = ", ".join(sorted(schema))
            raise ConfigError(f"{_key_text(prefix, (*path, key))}: unknown key (known: {known})")
    out: dict[str, Any] = {}
    for key, spec in schema.items():
        sub = (*path, key)
        if isinstance(spec, Mapping):
            out[key] = _validate(data.get(key, {}), spec, prefix, sub)
            continue
        if key not in data:
            if spec.required:
                raise ConfigError(f"{_key_text(prefix, sub)}: missing")
            out[key] = spec.default
            continue
        try:
            out[key] = spec.check(data[key])
        except ValueError as exc:
            raise ConfigError(f"{_key_text(prefix, sub)}: expected {exc}, got {data[key]!r}") from None
    return out


def schema_doc(schema: Mapping[str, Any], path: tuple[str, ...] = ()) -> list[str]:
    """One line per leaf: ``table.key = default  # doc`` (for README and --help texts)."""
    lines: list[str] = []
    for key, spec in schema.items():
        if isinstance(spec, Mapping):
            lines.extend(schema_doc(spec, (*path, key)))
        else:
            default = "(required)" if spec.required else repr(spec.default)
            lines.append(f"{'.'.join((*path, key))} = {default}  # {spec.doc}")
    return lines
