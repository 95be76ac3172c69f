"""Print our Tables 4.6, 4.7, 4.8 beside the seed's, for the seed damper (Table 4.5) and the
realistic automotive preset. Same as `rig design seed-tables --damper D` for each damper.

    .venv/bin/python scripts/seed_tables.py [--duration S] [--gains designed|seed]
"""
from __future__ import annotations

import argparse
import sys

from rig.cli import main

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", default="20")
    ap.add_argument("--gains", default="designed", choices=("designed", "seed"))
    a = ap.parse_args()
    rc = 0
    for damper in ("seed", "automotive"):
        print(f"\n===== damper {damper} =====", flush=True)
        rc |= main(["design", "seed-tables", "--damper", damper, "--gains", a.gains, "--duration", a.duration])
    sys.exit(rc)
