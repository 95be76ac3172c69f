"""`rig log repair LOG [--out FILE]`: a complete MCAP from a log cut short (kill -9, power loss)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from rig.commands import CommandSpec, add_commands
from rig.errors import RigError


def _arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_command", metavar="SUBCOMMAND")
    sub.required = True
    add_commands(sub, SUBCOMMANDS)


def _repair_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("log", metavar="LOG.mcap")
    r.add_argument("--out", default=None, metavar="FILE",
                   help="repaired log (default LOG-repaired.mcap beside LOG; may be LOG itself)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run_repair)


REPAIR_DESCRIPTION = ("Rewrite LOG (a run killed by SIGKILL or a power loss: no footer, a torn last chunk) "
                      "into a complete MCAP with every complete record, a summary and a footer, which any "
                      "MCAP reader opens (the stock mcap reader with its defaults).")
SUBCOMMANDS = (CommandSpec("repair", "rewrite a log cut short (killed run) into a complete MCAP", _repair_arguments,
                           REPAIR_DESCRIPTION),)
COMMAND = CommandSpec("log", "log tools: repair a log cut short", _arguments, "Tools for MCAP run logs.")


def run_repair(args) -> int:
    from rig.logs.mcaplog import repair

    src = Path(args.log)
    out = Path(args.out) if args.out else src.with_name(src.stem + "-repaired.mcap")
    if out.exists() and not out.is_file():
        raise RigError(f"--out {out} is not a regular file")
    counts = repair(src, out)
    if counts["messages"] == 0 and counts["channels"] == 0:
        out.unlink(missing_ok=True)
        raise RigError(f"{src}: no complete record in the log; nothing to repair")
    if args.json:
        print(json.dumps({"log": str(src), "out": str(out), **counts}))
    else:
        print(f"wrote {out}: {counts['messages']} messages on {counts['channels']} channels")
    return 0
