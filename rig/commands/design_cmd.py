"""`rig design STUDY`: offline design studies. Each study is a module in rig/commands/design/
with ``register(subparsers)``; they are discovered here."""
from __future__ import annotations

import importlib
import pkgutil


def register(subparsers) -> None:
    parser = subparsers.add_parser("design", help="offline design studies (delay margin, chapter tables, road, GA+LQG, H2/Hinf, reduction)")
    sub = parser.add_subparsers(dest="study", metavar="STUDY")
    sub.required = True
    import rig.commands.design as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            importlib.import_module(f"rig.commands.design.{info.name}").register(sub)
