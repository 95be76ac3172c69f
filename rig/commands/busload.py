"""`rig busload`: worst-case CAN bus load from the DBC, per bus configuration (rig.wire.busload)."""
from __future__ import annotations

import argparse
import json
import sys

from rig import DBC_PATH
from rig.commands import CommandSpec
from rig.wire.busload import CONFIGURATIONS, LOAD_LIMIT, all_bus_loads, bus_load, format_table

RUN_CONFIGURATIONS = ("4-post", "bench")
"""The configurations the rig runs; "all" (every message summed) is not one."""


HELP = "worst-case bus load from the DBC (4-post rig, bench, all)"
DESCRIPTION = ("Worst-case CAN bus load computed from the DBC with worst-case bit stuffing "
               "(Davis et al. 2007), per bus configuration: 4-post (RIG DRV SHAKER DAQ), bench "
               "(RIG DRV SHAKER BENCH) and all messages summed. The limit is 60 %. Exit code 1 when a "
               "configuration the rig runs (4-post, bench) is over it; the all-messages sum is a worst case, "
               "not a configuration, and only reported.")


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="loop rate [Hz] for the once-per-tick frames (default: the DBC's RigLoopRateHz, 500)")
    parser.add_argument("--bitrate", type=float, default=None, metavar="BIT/S",
                        help="nominal bitrate (default: the DBC's Baudrate, 1000000)")
    parser.add_argument("--config", choices=sorted(CONFIGURATIONS), default=None,
                        help="one bus configuration (default: all of them)")
    parser.add_argument("--dbc", default=str(DBC_PATH), help="DBC file (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(func=run)


COMMAND = CommandSpec("busload", HELP, _arguments, DESCRIPTION)


def run(args: argparse.Namespace) -> int:
    if args.config:
        loads = {args.config: bus_load(args.config, args.rate, args.dbc, args.bitrate)}
    else:
        loads = all_bus_loads(args.rate, args.dbc, args.bitrate)
    if args.json:
        json.dump({name: load.to_dict() for name, load in loads.items()}, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_table(loads))
    sys.stdout.flush()
    over = [name for name, load in loads.items() if name in RUN_CONFIGURATIONS and load.load > LOAD_LIMIT]
    if over:
        print(f"rig busload: error: {', '.join(over)} over the {LOAD_LIMIT * 100:g} % bus-load limit", file=sys.stderr)
        return 1
    return 0
