"""A command's or script's result on stdout: one JSON object with --json, else its text (light:
rig.errors only, when needed)."""
from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def print_result(result: Any, as_json: bool, text: Callable[[Any], str],
                 dumps: Callable[[Any], str] = json.dumps) -> int:
    """Print ``dumps(result)`` (--json) or ``text(result)``; returns 0, the exit code."""
    print(dumps(result) if as_json else text(result))
    return 0


def measure(prog: str, compute: Callable[[], T]) -> T | None:
    """A script's measurement: ``compute()``, or None after one line ``PROG: error: ...`` on
    stderr when it raises a RigError (bad input, no bus): the caller then exits 1."""
    from rig.errors import RigError

    try:
        return compute()
    except RigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return None
