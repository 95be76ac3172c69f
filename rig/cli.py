"""`rig` command line. Subcommands are modules in rig/commands/, each declaring its commands as
data (``COMMAND = CommandSpec(name, help, arguments, description)``, rig.commands); `build_parser`
makes every subparser from them in one place. Adding a command means adding a module, not
editing this file.
User errors (RigError) end as one line on stderr and exit 1; argparse errors exit 2.
SIGTERM is handled as SIGINT (a KeyboardInterrupt) so every command's ``finally`` runs (logs
closed, started processes ended); `rig run` and the identification commands handle both
themselves for an orderly stop. Every command ended by a signal exits 128 + its number, as a
shell reports it: 130 for SIGINT, 143 for SIGTERM (`signal_exit_code`). A closed stdout
(``rig busload | head``) ends quietly.
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import signal
import sys

from rig.errors import RigError


def build_parser(only: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The `rig` parser with every module of rig/commands/ (``only``: just those, e.g. the
    plant process's ``("plant",)``, which then skips importing the design studies)."""
    parser = argparse.ArgumentParser(
        prog="rig",
        description="Hardware-in-the-loop rig controller for an MR-damped car on a 4-post shaker.",
    )
    parser.add_argument("--version", action="version", version=f"rig {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    import rig.commands as commands_pkg

    for info in sorted(pkgutil.iter_modules(commands_pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("_") or info.ispkg:  # packages (design/) hold sub-subcommands
            continue
        if only is not None and info.name not in only:
            continue
        commands_pkg.add_commands(sub, commands_pkg.specs_of(importlib.import_module(f"rig.commands.{info.name}")))
    return parser


def version() -> str:
    """The installed package's version (pyproject), else "unknown"."""
    try:
        from importlib.metadata import version as dist_version

        return dist_version("rig")
    except Exception:
        return "unknown"


def signal_exit_code(signame: str | None) -> int:
    """128 + the number of the signal named ``signame`` (SIGINT when unknown or None)."""
    try:
        return 128 + int(signal.Signals[signame or "SIGINT"])
    except KeyError:
        return 128 + int(signal.SIGINT)


def _sigterm(signum, _frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


FAST_EXIT = frozenset({"run", "identify-lag", "identify-damper", "plant"})
"""Commands that, run from the command line, skip the interpreter's teardown once done (about
a second of freeing modules on a loaded machine): a bench run ends when its work is done."""


def main(argv: list[str] | None = None) -> int:
    code = _main(argv)
    if argv is None and sys.argv[1:2] and sys.argv[1] in FAST_EXIT:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os._exit(code)
    return code


def _main(argv: list[str] | None = None, only: tuple[str, ...] | None = None) -> int:
    parser = build_parser(only)
    args = parser.parse_args(argv)
    try:
        old = signal.signal(signal.SIGTERM, _sigterm)
    except ValueError:  # not in the main thread
        old = None
    try:
        return int(args.func(args) or 0)
    except RigError as exc:
        print(f"rig {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # Ctrl-C (no name) or _sigterm's KeyboardInterrupt("SIGTERM")
        print(f"rig {args.command}: interrupted", file=sys.stderr)
        return signal_exit_code(str(exc) or None)
    except BrokenPipeError:
        # the reader of stdout went away (| head): nothing more to say, and no traceback
        # from the interpreter's own flush at exit
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return 141
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
