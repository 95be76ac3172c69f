#!/usr/bin/env python
"""Drive-file iteration benchmark: one iteration beside a plain `rig run` of the same drive,
the inverse, and the identification's coherence against its length.

    .venv/bin/python scripts/bench_iterate.py [--target out/target/target.rsp] [--repeats 3]
        [--ident 20,40,60] [--json]

Side by side, alternating, each ``--repeats`` times (median and max printed):
- plain run: what `rig run --profile DRIVE.rsp --plant full --controller passive --no-log`
  does (rig.loop.run.execute: starts a virtual plant, runs, ends it);
- one iteration: what each `rig iterate` iteration does on its session's plant: check the
  drive against the post limits, write DRIVE.rsp, play it (rig.loop.run.execute joined to the
  plant), take the responses, RMS errors, correction through the inverse.
The baseline ratio the issue asks for is iteration / plain run <= 1.5. Then the inverse's
time (SVD per frequency), and for each identification length the averages and the multiple
coherence (median and 10th percentile over 0.5-20 Hz) per channel.
The target defaults to a fresh one from scripts/make_iteration_target.py (30 s).
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from controllers import twr
from rig.loop.run import RunConfig, execute
from rig.output import print_result
from rig.profiles.drive import DriveProfile, save_drive_file
from rig.profiles.iteration import (
    IterateOptions,
    RigSession,
    RigSettings,
    identify,
    limit_drive,
    load_target,
    responses,
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", default=None)
    ap.add_argument("--current", type=float, default=0.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ident", default="20,40,60", help="identification lengths [s] to compare")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench_iterate-"))
    say = lambda m: print(f"bench_iterate: {m}", file=sys.stderr, flush=True)  # noqa: E731
    target_path = args.target
    if target_path is None:
        say("making a 30 s target (scripts/make_iteration_target.py)")
        subprocess.run([sys.executable, str(Path(__file__).with_name("make_iteration_target.py")), "--out",
                        str(work / "target"), "--current", str(args.current), "--json"], check=True,
                       stdout=subprocess.DEVNULL)
        target_path = work / "target" / "target.rsp"
    target = load_target(target_path, 500.0)
    rate = 500.0
    settings = RigSettings(plant="full", controller="passive", current_a=args.current)
    res: dict = {"target": str(target_path), "samples": int(target.data.shape[0]), "identification": []}
    lengths = [float(v) for v in args.ident.split(",")]
    with RigSession(settings, say) as session:
        frf = None
        for L in lengths:
            opts = IterateOptions(ident_duration_s=L, log=False)
            f, info = identify(session, target.channels, opts, work, say)
            res["identification"].append({"duration_s": L, "averages": info["averages"],
                                          "wall_s": info["wall_time_s"],
                                          "multiple_coherence": info["multiple_coherence"]})
            frf = f
        opts = IterateOptions(log=False)
        t = []
        for _ in range(5):
            t0 = time.perf_counter()
            inv = twr.regularised_inverse(frf, opts.band, opts.method, opts.threshold, min_coherence=opts.min_coherence)
            t.append(time.perf_counter() - t0)
        res["inverse_s"] = {"median": round(statistics.median(t), 4), "max": round(max(t), 4),
                            "bins": int(frf.f.size), "channels": len(target.channels)}
        drive = twr.initial_drive(target.data, inv, rate)
        full, _ = limit_drive(drive, rate, None, "scale", "drive", say)
        base = save_drive_file(DriveProfile(rate, full, {"name": "bench"}), work / "bench_drive.rsp")
        plain, it = [], []
        for k in range(args.repeats):
            t0 = time.perf_counter()
            s = execute(RunConfig(controller="passive", profile=str(base), duration=None, plant="full", log=None,
                                  law_options={"current_a": args.current}))
            plain.append(time.perf_counter() - t0)
            assert s["exit_reason"] == "completed", s["message"]
            t0 = time.perf_counter()
            x, _ = limit_drive(full, rate, None, "scale", "drive", say)
            p = save_drive_file(DriveProfile(rate, x, {"name": "it"}), work / f"it_{k}.rsp")
            _, history = session.run(p, None)
            y = responses(history, target.channels, target.data.shape[0])
            twr.rms_error_pct(target.data, y, rate, opts.error_band)
            twr.correct(x, target.data - y, inv, rate, opts.gain)
            it.append(time.perf_counter() - t0)
            say(f"repeat {k + 1}: plain run {plain[-1]:.2f} s, one iteration {it[-1]:.2f} s")
    res["plain_run_s"] = {"median": round(statistics.median(plain), 3), "max": round(max(plain), 3)}
    res["iteration_s"] = {"median": round(statistics.median(it), 3), "max": round(max(it), 3)}
    res["ratio_median"] = round(res["iteration_s"]["median"] / res["plain_run_s"]["median"], 3)
    res["baseline_ratio"] = 1.5
    return print_result(res, args.json, lambda r: format_text(r, args.current, args.repeats))


def format_text(res: dict, current: float, repeats: int) -> str:
    lines = [f"30 s drive, full plant, lockstep, passive {current:g} A, {repeats} repeats (alternating)",
             f"{'':24}{'median [s]':>12}{'max [s]':>10}",
             f"{'plain rig run':24}{res['plain_run_s']['median']:>12.2f}{res['plain_run_s']['max']:>10.2f}",
             f"{'one iteration':24}{res['iteration_s']['median']:>12.2f}{res['iteration_s']['max']:>10.2f}",
             f"ratio iteration / plain run: {res['ratio_median']:.2f} (baseline <= 1.5)",
             (f"inverse ({res['inverse_s']['bins']} bins, {res['inverse_s']['channels']} channels): "
              f"median {res['inverse_s']['median'] * 1e3:.0f} ms, max {res['inverse_s']['max'] * 1e3:.0f} ms (baseline <= 2 s)"),
             "identification length vs multiple coherence (0.5-20 Hz, median / 10th percentile):"]
    for row in res["identification"]:
        cells = ", ".join(f"{c.replace('WHEEL_ACCEL_', '')} {v['median']:.3f}/{v['p10']:.3f}"
                          for c, v in row["multiple_coherence"].items())
        lines.append(f"  {row['duration_s']:>5.0f} s, {row['averages']:>3} averages: {cells}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
