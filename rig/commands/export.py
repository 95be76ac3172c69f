"""`rig export LOG.mcap --to csv|mat|mf4|blf|asc`: a run log into the formats other tools open."""
from __future__ import annotations

import argparse
import json
import sys

from rig.commands import CommandSpec

FORMATS = ("csv", "mat", "mf4", "blf", "asc")  # rig.logs.export.FORMATS (imported on use)


HELP = "a run log as CSV / MAT (decoded signals) or MF4 / BLF / ASC (raw bus)"
DESCRIPTION = """Export an MCAP run log. csv, mat: the frames decoded through the DBC, one column
per signal in SI units, one row per DAQ sample, time from 0 s. mf4: the raw bus as ASAM MDF 4 bus
logging (asammdf's extract_bus_logging decodes it with dbc/rig.dbc, which is attached). blf, asc:
the raw bus through python-can's writers. See docs/logs.md."""  # argparse re-wraps it


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.mcap", help="run log (rig run, rig identify-*)")
    p.add_argument("--to", required=True, choices=FORMATS, help="output format")
    p.add_argument("--signals", default=None, metavar="NAMES",
                   help="comma-separated signal names or patterns (BODY_ACCEL_*,TYRE_LOAD_FL); raw "
                        "formats keep the frames that carry them (default: every signal but "
                        "COUNTER and CRC; every frame)")
    p.add_argument("--out", default=None, metavar="FILE", help="output file (default LOG with the "
                   "format's suffix)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


COMMAND = CommandSpec("export", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    from rig.logs.export import export

    result = export(args.log, args.to, args.out, args.signals)
    if args.json:
        print(json.dumps(result))
        return 0
    what = (f"{result['rows']} rows x {len(result['columns'])} signals" if "rows" in result
            else f"{result['frames']} frames")
    print(f"wrote {result['out']}: {what}")
    if result.get("undecodable_frames"):
        print(f"rig export: warning: {result['undecodable_frames']} frames the DBC cannot decode "
              f"were left out", file=sys.stderr)
    return 0
