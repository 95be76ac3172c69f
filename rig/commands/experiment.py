"""`rig experiment`: passive, skyhook, II and I under the bump and both random drives, on the
quarter and the full plant, over several drive seeds (Table 4.9 side by side)."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from rig.commands import CommandSpec
from rig.errors import ConfigError
from rig.experiment.campaign import (
    CONTROLLERS,
    DEFAULT_SEEDS,
    DRIVES,
    EXECUTORS,
    _jsonable,
    format_tables,
    run_experiment,
    saturation_warnings,
)
from rig.profiles.drive import DRIVE_SEED

HELP = ("the chapter's rig comparison: 4 controllers x bump/random/random-road x seeds, "
        "quarter and full plant, Table 4.9 beside ours, CSV/JSON + plots")
DESCRIPTION = ("Runs passive, skyhook, controller II and controller I on the quarter and the full "
               "(4-post) plant under the rig's bump and the two readings of the chapter's "
               "'random 0.1-20 Hz' drive: 'random' (flat displacement PSD over 0.1-20 Hz, 10 mm "
               "peak, mostly wheel-hop excitation) and 'random-road' (a road's displacement PSD, "
               "ISO 8608 grade B, n^-2, at 72 km/h, band-limited to 0.1-20 Hz: excites the body "
               "mode as a road does). Each random drive runs over --seeds drive seeds (the bump "
               "once). Every run is a closed-loop `rig run` on its own virtual plant process and "
               "channel (CAN frames, lockstep by default). Prints one table per plant and drive "
               "(mean +- std over seeds, change against passive, the chapter's Table 4.9 change "
               "beside it), writes DIR/experiment_table.csv, DIR/experiment.json and the plots.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", choices=("quarter", "full", "both"), default="both",
                   help="plant model (default both: quarter and full)")
    p.add_argument("--drives", default=",".join(DRIVES), metavar="LIST",
                   help=f"comma-separated drives (default {','.join(DRIVES)}; any `rig run --profile` name)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), metavar="LIST",
                   help=f"comma-separated controllers (default {','.join(CONTROLLERS)})")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, metavar="N",
                   help=f"drive seeds 1..N for each random drive (default {DEFAULT_SEEDS})")
    p.add_argument("--first-seed", type=int, default=DRIVE_SEED, metavar="K",
                   help=f"first drive seed (default {DRIVE_SEED}, as in `rig run` and `rig profile`: seeds K..K+N-1)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help="plant clock (default lockstep)")
    p.add_argument("--executor", choices=EXECUTORS, default="process",
                   help="where the runs go: process (a local pool, default), serial (this process), "
                        "dask (a Dask cluster: a local one of --workers processes, or --scheduler)")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="with --executor dask: a running scheduler (e.g. tcp://127.0.0.1:8786); each of its "
                        "workers brings up its own virtual rig per run (needs this package installed there)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="runs in parallel, each with its own plant (default: 2, or 1 on one CPU)")
    p.add_argument("--out", default="out/experiment", metavar="DIR",
                   help="tables, plots (and logs) directory (default out/experiment)")
    p.add_argument("--no-plots", action="store_true", help="write the tables only")
    p.add_argument("--logs", action="store_true", help="also write an MCAP log per run into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(func=run)


COMMAND = CommandSpec("experiment", HELP, _arguments, DESCRIPTION)


def _list(text: str, what: str) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    if not items:
        raise ConfigError(f"--{what} needs at least one name")
    return items


def _bar(n: int):
    """Progress over the campaign's n runs (rig.progress): on a terminal one redrawn line with
    the ETA and each run's line above it, else plain lines (each run's, and the count every 10
    %). On stderr with --json too: a campaign takes minutes, and stdout keeps its one object."""
    from rig.progress import Progress

    return Progress("rig experiment", total=n, unit="runs", digits=0)


def run(args) -> int:
    def say(msg: str) -> None:
        print(f"rig experiment: {msg}", file=sys.stderr, flush=True)

    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    if args.scheduler and args.executor != "dask":
        raise ConfigError("--scheduler goes with --executor dask")
    controllers = _list(args.controllers, "controllers")
    from rig.loop import LAW_NAMES

    bad = [c for c in controllers if c not in LAW_NAMES]
    if bad:
        raise ConfigError(f"unknown controller {bad[0]!r}; known: {', '.join(LAW_NAMES)}")
    drives = _list(args.drives, "drives")
    from rig.profiles.drive import make_profile

    for d in drives:  # refuse a bad drive before any process starts
        make_profile(d, duration=args.duration, seed=args.first_seed)
    plants = ("quarter", "full") if args.plant == "both" else (args.plant,)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    res = run_experiment(plants=plants, drives=drives, controllers=controllers, seeds=seeds,
                         duration=args.duration, clock=args.clock, workers=args.workers,
                         executor=args.executor, scheduler=args.scheduler, out=args.out, logs=args.logs,
                         plots=not args.no_plots, progress=say, progress_bar=_bar)
    if args.json:
        print(json.dumps(res, default=_jsonable))
    else:
        print(f"{len(res['runs'])} runs, {args.clock}, {args.duration:g} s each, executor {args.executor}:")
        print(format_tables(res["tables"]))
        for key in ("csv", "json"):
            if res.get(key):
                print(f"wrote {res[key]}")
        for p in res["plots"]:
            print(f"wrote {p}")
        print(f"wall time: {res['wall_time_s']:.1f} s ({res['runs_wall_time_s']:.1f} s for the "
              f"{len(res['runs'])} runs)")
    for line in saturation_warnings(res["tables"]):  # a clipped figure is a warning, not a silent number
        say(f"warning: {line}")
    bad_runs = [r for r in res["runs"] if r["exit_reason"] != "completed"]
    for r in bad_runs:
        say(f"error: {r['controller']} on {r['plant']}/{r['drive']} seed {r['seed']} ended with {r['exit_reason']}")
    return 1 if bad_runs else 0
