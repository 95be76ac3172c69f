"""Print our Tables 4.6, 4.7, 4.8 beside the chapter's, for the chapter's damper (Table 4.5) and the
realistic automotive preset. Same as `rig design chapter-tables --damper D` for each damper.

    .venv/bin/python scripts/chapter_tables.py [--duration S] [--gains designed|chapter]
"""
from __future__ import annotations

import argparse
import sys

from rig.cli import main

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", default="20")
    ap.add_argument("--gains", default="designed", choices=("designed", "chapter"))
    a = ap.parse_args()
    rc = 0
    for damper in ("chapter", "automotive"):
        print(f"\n===== damper {damper} =====", flush=True)
        rc |= main(["design", "chapter-tables", "--damper", damper, "--gains", a.gains, "--duration", a.duration])
    sys.exit(rc)
