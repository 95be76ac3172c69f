"""CLI subcommands, one module each, discovered by rig.cli. Each module declares its commands as
data: ``COMMAND = CommandSpec(...)`` (or ``COMMANDS = (CommandSpec(...), ...)`` for a module with
several, in the order `rig --help` lists them); `add_commands` makes their subparsers, for
`rig` (rig.cli) and for `rig design` (rig.commands.design_cmd) alike."""
from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable
from types import ModuleType
from typing import Any, NamedTuple


class CommandSpec(NamedTuple):
    """One subcommand: its name and texts, and ``arguments(parser)``, which adds its options
    and sets ``func`` (``parser.set_defaults(func=run)``), called when the parser is built."""

    name: str
    help: str
    arguments: Callable[[argparse.ArgumentParser], None]
    description: str | None = None
    formatter_class: type[argparse.HelpFormatter] | None = None


def specs_of(module: ModuleType) -> tuple[CommandSpec, ...]:
    """The commands ``module`` declares (its COMMANDS, else its COMMAND)."""
    specs = getattr(module, "COMMANDS", None)
    return tuple(specs) if specs is not None else (module.COMMAND,)


def add_commands(subparsers: Any, specs: Iterable[CommandSpec]) -> None:
    """A subparser of ``subparsers`` for each of ``specs``, in their order."""
    for spec in specs:
        extra = {} if spec.formatter_class is None else {"formatter_class": spec.formatter_class}
        parser = subparsers.add_parser(spec.name, help=spec.help, description=spec.description, **extra)
        spec.arguments(parser)
