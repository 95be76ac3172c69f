"""`rig experiment`: passive, skyhook, II and I under bump and random drives (Table 4.9)."""
from __future__ import annotations

import json
import os
import sys

from rig.experiment import format_table, run_experiment
from rig.profiles import DRIVE_SEED


def register(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="the seed's rig comparison: 4 controllers x bump/random, table + plots",
                              description="Runs passive, skyhook, controller II and controller I under the "
                                          "rig's bump and the random 0.1-20 Hz drive, each a closed-loop run "
                                          "on its own virtual plant, then prints a table like Table 4.9 and "
                                          "writes plots.")
    p.add_argument("--plant", choices=("quarter", "full", "both"), default="quarter",
                   help="plant model (default quarter; both: quarter then full)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help="plant clock (default lockstep)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="runs in parallel, each with its own plant (default: 2, or 1 on one CPU)")
    p.add_argument("--seed", type=int, default=DRIVE_SEED, help=f"random drive seed (default {DRIVE_SEED}, as in `rig run` and `rig profile`)")
    p.add_argument("--out", default="out/experiment", metavar="DIR", help="plots (and logs) directory (default out/experiment)")
    p.add_argument("--logs", action="store_true", help="also write an MCAP log per run into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(func=run)


def run(args) -> int:
    def say(msg: str) -> None:
        print(f"rig experiment: {msg}", file=sys.stderr, flush=True)

    plants = ("quarter", "full") if args.plant == "both" else (args.plant,)
    results = []
    for plant in plants:
        res = run_experiment(plant=plant, duration=args.duration, clock=args.clock, workers=args.workers,
                             out=args.out, logs=args.logs, seed=args.seed, progress=say)
        results.append(res)
        if not args.json:
            print(f"\n{plant} plant, {args.clock}, {args.duration:g} s per run:")
            print(format_table(res["table"]))
            for p in res["plots"]:
                print(f"wrote {p}")
            print(f"wall time: {res['wall_time_s']:.1f} s ({res['runs_wall_time_s']:.1f} s for the "
                  f"{len(res['runs'])} runs)")
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else {"experiments": results}))
    bad = [r for res in results for r in res["runs"] if r["exit_reason"] != "completed"]
    for r in bad:
        print(f"rig experiment: error: {r['controller']} on {r['drive']} ended with {r['exit_reason']}", file=sys.stderr)
    return 1 if bad else 0
