"""`rig` command line. Subcommands are modules in rig/commands/, each with
``register(subparsers)``; adding a command means adding a module, not editing this file.
User errors (RigError) end as one line on stderr and exit 1; argparse errors exit 2.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from rig.errors import RigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rig",
        description="Hardware-in-the-loop rig controller for an MR-damped car on a 4-post shaker.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    import rig.commands as commands_pkg

    for info in sorted(pkgutil.iter_modules(commands_pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("_") or info.ispkg:  # packages (design/) hold sub-subcommands
            continue
        module = importlib.import_module(f"rig.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RigError as exc:
        print(f"rig {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"rig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
