"""`rig iterate --target FILE`: drive-file iteration (time waveform replication) on the rig."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rig.commands import CommandSpec
from rig.errors import RigError
from rig.logs.live import add_live_options, live_port
from rig.profiles.iteration import (
    GROUPS,
    IterateOptions,
    IterationError,
    RigSettings,
    load_target,
    run_iteration,
)

CONTROLLERS = ("passive", "skyhook", "II", "I", "lqg")


HELP = "drive-file iteration: find the post drives that reproduce a measured target"
DESCRIPTION = ("Time waveform replication. Identifies the rig (random drive on the posts played and logged, H1 FRF from "
               "its record), inverts the FRF per frequency (regularised), then iterates: drive -> rig -> "
               "response; drive += gain x inverse(target - response), until every channel's RMS error "
               "(band-passed) is below the tolerance. Every drive is checked against the post limits "
               "(as `rig profile` does) before it plays. Without --bus it starts one virtual plant for "
               "all runs; with --bus it joins a bus whose plant is already running. Writes "
               "DIR/drive_final.rsp (FL FR RL RR in m at the loop rate, sample 0 = drive start), "
               "drive_final.csv, response_final.rsp, frf.png, iterations.png and result.json.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", required=True, metavar="FILE",
                   help="target: RPC III (.rsp .drv .tim; DESC.CHAN_n = DBC signal, e.g. WHEEL_ACCEL_FL) or "
                        "CSV (t_s then signal columns, SI units)")
    p.add_argument("--channels", choices=tuple(GROUPS), default=None,
                   help="which of the target's channels to replicate (default: all of them)")
    p.add_argument("--plant", choices=("quarter", "full"), default="full",
                   help="plant model (the virtual one started, or the one on --bus; default full)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="control law active during every run (default: passive at --current)")
    g.add_argument("--current", type=float, default=None, metavar="A",
                   help="MR dampers at this fixed coil current [A] (default 0, the driver minimum: the automotive damper is then nearly linear)")
    p.add_argument("--iterations", type=int, default=8, metavar="N", help="iteration limit (default 8)")
    p.add_argument("--tolerance", type=float, default=5.0, metavar="PCT",
                   help="stop when every channel's RMS error is at most PCT %% (default 5)")
    p.add_argument("--gain", type=float, default=0.7, metavar="G", help="correction gain in (0, 1] (default 0.7)")
    p.add_argument("--inverse", choices=("tsvd", "tikhonov"), default="tsvd",
                   help="regularised inverse per frequency: truncated SVD (drop singular values below "
                        "THRESHOLD x the largest) or Tikhonov (lambda = THRESHOLD x the largest) (default tsvd)")
    p.add_argument("--threshold", type=float, default=0.05,
                   help="inverse threshold relative to the largest singular value (default 0.05). Body "
                        "acceleration on 4 corners has rank 3 (heave, pitch, roll): the warp singular value "
                        "falls below it and is dropped (tsvd) or damped (tikhonov)")
    p.add_argument("--band", type=float, nargs=2, default=(1.5, 20.0), metavar=("LO", "HI"),
                   help="band of the inverse model [Hz], raised-cosine taper 20 %% beyond (default 1.5 20: below "
                        "~2 Hz a wheel accelerometer carries little of the displacement and correcting there makes "
                        "the drive drift into the stroke; use 0.5 20 for body acceleration or deflection targets)")
    p.add_argument("--error-band", type=float, nargs=2, default=(0.5, 20.0), metavar=("LO", "HI"),
                   help="band of the RMS error [Hz] (default 0.5 20)")
    p.add_argument("--ident-duration", type=float, default=60.0, metavar="S",
                   help="identification drive length [s] (default 60)")
    p.add_argument("--ident-amplitude", type=float, default=0.005, metavar="M",
                   help="identification drive RMS displacement [m] (default 0.005, about an ISO B road at 72 km/h: "
                        "identify at the level the drive will have, the MR dampers are not linear)")
    p.add_argument("--ident-shape", choices=("velocity", "displacement"), default="velocity",
                   help="identification spectrum: velocity = flat velocity PSD, road-like (default); "
                        "displacement = flat displacement PSD")
    p.add_argument("--min-coherence", type=float, default=0.5,
                   help="zero the inverse where any channel's multiple coherence is below this (default 0.5)")
    p.add_argument("--ident-from-log", action="store_true",
                   help="read the identification samples back from its MCAP log instead of the loop's record")
    p.add_argument("--update-model", action="store_true",
                   help="add each iteration's drive and response to the FRF estimate and re-invert")
    p.add_argument("--on-limit", choices=("scale", "refuse"), default="scale",
                   help="a drive that breaks a post limit: scale it down (default) or stop")
    p.add_argument("--drive", default=None, metavar="FILE", help="start from this drive (.rsp or .csv)")
    p.add_argument("--reference-drive", default=None, metavar="FILE",
                   help="the road that made the target (.rsp/.csv): report the final drive against it "
                        "(RMS difference and peak ratio per post, both band-passed 2-20 Hz)")
    p.add_argument("--bus", default=None, metavar="SPEC",
                   help="join an existing bus (e.g. rigvbus:rig0) instead of starting the virtual rig")
    p.add_argument("--rate", type=float, default=500.0, help="loop rate [Hz] (default 500)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help="plant clock (default lockstep)")
    p.add_argument("--plant-config", default=None, metavar="FILE", help="TOML config for the virtual plant")
    p.add_argument("--no-log", action="store_true", help="write no MCAP logs (default: DIR/identification.mcap and DIR/iteration_NN.mcap)")
    p.add_argument("--out", default="out/iterate", metavar="DIR", help="output directory (default out/iterate)")
    add_live_options(p, "every run (identification and each iteration: its log's channels, one port for "
                        "all runs; a Foxglove client reconnects between runs)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(func=run)


COMMAND = CommandSpec("iterate", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    def say(msg: str) -> None:
        print(f"rig iterate: {msg}", file=sys.stderr, flush=True)

    port = live_port(args)  # a bad --live-port: refused (one line) before the target is read
    if args.controller is not None and args.controller != "passive" and args.current is not None:
        raise IterationError("--current applies to the passive dampers only")
    controller = args.controller or "passive"
    current = args.current if args.current is not None else (0.0 if controller == "passive" else None)
    target = load_target(args.target, args.rate, args.channels)
    settings = RigSettings(plant=args.plant, controller=controller, current_a=current, bus=args.bus,
                           rate=args.rate, clock=args.clock, plant_config=args.plant_config,
                           live_port=port)
    for name, (lo, hi) in (("--band", args.band), ("--error-band", args.error_band)):
        if not (0 < lo < hi <= args.rate / 2):
            raise IterationError(f"{name} must satisfy 0 < LO < HI <= rate/2, got {lo:g} {hi:g}")
    opts = IterateOptions(iterations=args.iterations, tolerance_pct=args.tolerance, gain=args.gain,
                          method=args.inverse, threshold=args.threshold, band=tuple(args.band),
                          error_band=tuple(args.error_band), ident_duration_s=args.ident_duration,
                          ident_amplitude_m=args.ident_amplitude, ident_shape=args.ident_shape,
                          min_coherence=args.min_coherence, ident_from_log=args.ident_from_log,
                          update_model=args.update_model,
                          on_limit=args.on_limit, drive=args.drive, log=not args.no_log)
    if not (0 < opts.threshold < 1):
        raise IterationError(f"--threshold must lie in (0, 1), got {opts.threshold:g}")
    chans = target.channels
    say(f"target {args.target}: {', '.join(chans)}, {target.data.shape[0]} samples "
        f"({(target.data.shape[0] - 1) / target.rate:.2f} s)")
    header_done: list[bool] = []

    def on_iteration(row: dict) -> None:
        if not header_done:
            say("iter  " + "  ".join(f"{c:>15}" for c in chans) + "   (RMS error %)")
            header_done.append(True)
        say(f"{row['iteration']:>4}  " + "  ".join(f"{row['rms_error_pct'][c]:>15.2f}" for c in chans)
            + (f"   drive scaled x{row['scaled']:g}" if row["scaled"] else ""))

    out = Path(args.out)
    try:
        result = run_iteration(target, settings, opts, out, say, on_iteration)
    except RigError as exc:
        if args.json:
            print(json.dumps({"converged": False, "iterations": [], "error": str(exc)}))
        raise
    if args.reference_drive:
        from rig.profiles.drive import load_drive_file
        from rig.profiles.iteration import drive_vs_road

        ref = load_drive_file(args.reference_drive)
        if ref.rate_hz != args.rate:
            ref = ref.resample(args.rate)
        final = load_drive_file(result["drive_final"])
        n = min(ref.n, final.n)
        result["versus_reference"] = drive_vs_road(final.x[:n], ref.x[:n], args.rate)
        say("final drive vs reference (2-20 Hz): " + ", ".join(
            f"{c} {v['rms_diff_pct']} % RMS, peak x{v['peak_ratio']}" for c, v in result["versus_reference"].items()))
    (out / "result.json").write_text(json.dumps(result, indent=1, default=float))
    if args.json:
        print(json.dumps(result, default=float))
    else:
        last = result["iterations"][-1]
        state = "converged" if result["converged"] else "not converged"
        print(f"iterate: {state} after {last['iteration']} iteration(s); worst channel "
              f"{max(result['final_rms_error_pct'].values()):.2f} % in iteration {result['final_iteration']} "
              f"(tolerance {args.tolerance:g} %); drive {result['drive_final']}")
    return 0 if result["converged"] else 4
