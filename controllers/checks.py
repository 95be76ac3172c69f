"""The one field validator of the parameter dataclasses (controllers/ and, since rig/ may import
controllers/, rig/ too): ``@checked(Rule(...), ...)`` gives a dataclass a ``__post_init__`` that
raises a one-line ValueError naming the first field that breaks a rule."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from numbers import Real
from typing import Any, TypeVar

T = TypeVar("T")


def finite_positive(value: object) -> bool:
    """A real number, finite and > 0."""
    return isinstance(value, Real) and math.isfinite(value) and float(value) > 0.0


def finite_nonnegative(value: object) -> bool:
    """A real number, finite and >= 0."""
    return isinstance(value, Real) and math.isfinite(value) and float(value) >= 0.0


def check_fields(obj: Any, ok: Callable[[Any], bool], message: str, names: Iterable[str]) -> None:
    """ValueError unless ``ok(value)`` for each named field of ``obj``, in order. ``message`` is
    formatted with ``cls`` (the class name), ``name`` and ``value`` of the first that fails."""
    for name in names:
        value = getattr(obj, name)
        if not ok(value):
            raise ValueError(message.format(cls=type(obj).__name__, name=name, value=value))


@dataclass(frozen=True)
class Rule:
    """``ok(value)`` must hold for the fields ``names`` (None: every field no other rule names);
    ``message`` as in :func:`check_fields`."""

    ok: Callable[[Any], bool]
    message: str
    names: tuple[str, ...] | None = None


def checked(*rules: Rule) -> Callable[[type[T]], type[T]]:
    """Class decorator, placed below ``@dataclass`` (the dataclass must see the ``__post_init__``
    it adds): on construction the rules are checked in turn."""
    named = {name for rule in rules if rule.names is not None for name in rule.names}

    def post_init(self: Any) -> None:
        for rule in rules:
            names = rule.names
            if names is None:
                names = tuple(f.name for f in fields(self) if f.name not in named)
            check_fields(self, rule.ok, rule.message, names)

    def decorate(cls: type[T]) -> type[T]:
        cls.__post_init__ = post_init  # type: ignore[attr-defined]
        return cls

    return decorate
