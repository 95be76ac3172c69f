"""`rig report LOG.mcap`: per-corner metrics and PNG plots from a run log."""
from __future__ import annotations

import argparse
import json

from rig.commands import CommandSpec
from rig.logs.report import build_report

HELP = "metrics and plots (time histories, PSD, response) of a run log"
DESCRIPTION = ("Per-corner RMS and peak of body acceleration, suspension "
               "deflection and tyre dynamic load (plus settling time for a "
               "bump) and PNG plots from an MCAP run log.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.mcap", help="run log written by rig run")
    p.add_argument("--out", default=None, metavar="DIR", help="directory for the PNGs (default: LOG without .mcap)")
    p.add_argument("--no-plots", action="store_true", help="metrics only")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


COMMAND = CommandSpec("report", HELP, _arguments, DESCRIPTION)


UNITS = {"body_accel": "m/s^2", "wheel_accel": "m/s^2", "deflection": "m", "post": "m", "tyre_load": "N"}


def _unit(key: str) -> str:
    """SI unit of a metric key such as body_accel_rms or tyre_load_settling_s."""
    if key.endswith("_s"):
        return "s"
    return next((u for q, u in UNITS.items() if key.startswith(q)), "-")


def run(args) -> int:
    import os

    try:
        size = os.stat(args.log).st_size if os.path.isfile(args.log) else 0
    except OSError:
        size = 0
    if size > 50e6:  # progress for a long read only (~1 s per 30 MB): a bad file is one line
        from rig.progress import job

        with job("rig report", total=round(size / 1e6, 1), unit="MB", what=f"reading {args.log}",
                 json_mode=args.json, digits=0) as bar:
            rep = build_report(args.log, args.out, plots=not args.no_plots,
                               progress=lambda n: bar.update(n / 1e6))
    else:
        rep = build_report(args.log, args.out, plots=not args.no_plots)
    from rig.commands.run import warn_saturated

    warn_saturated("rig report", rep.get("saturated", {}), rep.get("saturated_counted_in", "frames"))
    if args.json:
        print(json.dumps(rep))
        return 0
    print(f"{rep['controller']} on {rep['profile']} ({rep['plant']}), {rep['run_samples']} samples, "
          f"exit {rep['exit_reason']}{'' if rep['complete_log'] else ', log cut short (no footer)'}")
    keys = list(next(iter(rep["metrics"].values())).keys()) if rep["metrics"] else []
    print(f"{'corner':6} " + " ".join(f"{k + ' [' + _unit(k) + ']':>24}" for k in keys))
    for c, m in rep["metrics"].items():
        print(f"{c:6} " + " ".join(f"{'-' if m[k] is None else format(m[k], '.5g'):>24}" for k in keys))
    for p in rep["plots"]:
        print(f"wrote {p}")
    return 0
