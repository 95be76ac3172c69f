"""`rig reset`: clear a latched e-stop or interlock, as a person does with a reset button
(rig.loop.reset, docs/safety.md). The only way a latch clears: no heartbeat mode and no new run
does."""
from __future__ import annotations

import argparse
import json
import sys

from rig.commands import CommandSpec

EXIT_STILL_LATCHED = 3


HELP = "clear a latched e-stop / interlock (answers the nodes' challenge)"
DESCRIPTION = ("Clear a latched e-stop or interlock of the shaker and the damper driver. An ESTOP "
               "heartbeat (from any sender) or a shaker interlock latches them; only this reset clears the "
               "latch: it reads the challenge each latched node publishes (SHAKER_STATUS, DRV_LATCH) and "
               "answers it with a RIG_RESET frame. A mode change or a new run never clears a latch. Run it "
               "on a plant you can see: it is the reset button. Exit 0 when nothing is latched afterwards, "
               "3 when a latch stayed, 1 when no node answered.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bus", default=None, help="bus INTERFACE:CHANNEL of the rig (default rigvbus:rig0)")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="how long to wait for the nodes' status each time [s] (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


COMMAND = CommandSpec("reset", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    from rig.bus import DEFAULT_BUS, open_bus
    from rig.errors import RigError
    from rig.loop.reset import Resetter

    if not 0 < args.timeout <= 60:
        raise RigError(f"--timeout must be in (0, 60] s, got {args.timeout:g}")
    spec = args.bus or DEFAULT_BUS
    bus = open_bus(spec)
    try:
        result = Resetter(bus, timeout=args.timeout).run()
    finally:
        bus.shutdown()
    if args.json:
        print(json.dumps({"bus": spec, **result.as_dict()}))
    elif not result.before.latched:
        print(f"rig reset: nothing latched on {spec} ({result.before.describe()})")
    elif result.ok:
        print(f"rig reset: cleared on {spec}: was {result.before.describe()}; now {result.after.describe()}")
    if not result.ok:
        print(f"rig reset: error: still latched on {spec}: {result.after.describe()}", file=sys.stderr)
        return EXIT_STILL_LATCHED
    return 0
