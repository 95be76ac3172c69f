"""`rig log repair LOG [--out FILE]`: a complete MCAP from a log cut short (kill -9, power loss)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from rig.errors import RigError


def register(subparsers) -> None:
    p = subparsers.add_parser("log", help="log tools: repair a log cut short",
                              description="Tools for MCAP run logs.")
    sub = p.add_subparsers(dest="log_command", metavar="SUBCOMMAND")
    sub.required = True
    r = sub.add_parser("repair", help="rewrite a log cut short (killed run) into a complete MCAP",
                       description="Rewrite LOG (a run killed by SIGKILL or a power loss: no footer, "
                                   "a torn last chunk) into a complete MCAP with every complete "
                                   "record, a summary and a footer, which any MCAP reader opens "
                                   "(the stock mcap reader with its defaults).")
    r.add_argument("log", metavar="LOG.mcap")
    r.add_argument("--out", default=None, metavar="FILE",
                   help="repaired log (default LOG-repaired.mcap beside LOG; may be LOG itself)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run_repair)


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
        print(f"wrote {out}: {counts['messages']} messages on {counts['channels']} channels",
              file=sys.stderr if False else sys.stdout)
    return 0
