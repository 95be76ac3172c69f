"""`rig design STUDY`: offline design studies. Each study is a module in rig/commands/design/
declaring ``COMMAND = CommandSpec(...)``; they are discovered here."""
from __future__ import annotations

import argparse
import importlib
import pkgutil

from rig.commands import CommandSpec, add_commands, specs_of


def _arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", metavar="STUDY")
    sub.required = True
    import rig.commands.design as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            add_commands(sub, specs_of(importlib.import_module(f"rig.commands.design.{info.name}")))


COMMAND = CommandSpec(
    "design", "offline design studies (delay margin, chapter tables, road, GA+LQG, H2/Hinf, reduction)", _arguments)
