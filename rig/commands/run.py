"""`rig run`: one closed-loop experiment on the virtual rig (default) or an existing bus."""
from __future__ import annotations

import argparse
import json
import sys

from rig.cli import signal_exit_code
from rig.commands import CommandSpec
from rig.errors import RigError
from rig.logs.live import add_live_options, live_port
from rig.loop import LAW_NAMES
from rig.loop.run import RunConfig, execute
from rig.profiles.drive import DRIVE_SEED

EXIT_TRIPPED = 3


HELP = "closed-loop run: drive profile to the posts, control law per corner, MCAP log"
DESCRIPTION = ("Closed-loop rig run. Without --bus it starts the virtual rig (a `rig plant` "
               "on a fresh rigvbus channel) and ends it afterwards; with --bus it joins an "
               "existing bus and plant (e.g. socketcan:can0 on a bench).")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", choices=tuple(LAW_NAMES), default="I",
                   help="control law (default I; smc is the registry's SMC law, the same design as I at its "
                        "default 28 ms lag; with --lag-file both take tau from the file)")
    p.add_argument("--profile", default="random",
                   help="bump, chapter-bump, random, iso-A..iso-H, sweep, or a drive FILE.csv / FILE.rsp (RPC III) (default random)")
    p.add_argument("--duration", type=float, default=None,
                   help="profile duration [s] (default: the profile's own: random and iso 20 s, bump long "
                        "enough for both axles plus 3 s, sweep 30 s, a CSV file its length)")
    p.add_argument("--plant", choices=("quarter", "full"), default="quarter",
                   help="virtual plant model (default quarter; ignored with --bus)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="lockstep",
                   help="lockstep: the plant waits for each command (default); realtime: wall clock")
    p.add_argument("--bus", default=None, help="join an existing bus INTERFACE:CHANNEL instead of "
                   "starting the virtual rig (e.g. rigvbus:rig0, socketcan:can0)")
    p.add_argument("--channel", default=None, metavar="NAME",
                   help="name of the virtual rig's rigvbus channel when the rig is started here (default: a "
                        "fresh name); `python -m can.logger -i rigvbus -c NAME` then records the run")
    p.add_argument("--log", default="out/run.mcap",
                   help="MCAP log file (default out/run.mcap; a run that fails never replaces an existing log: "
                        "its log is kept as NAME.failed.mcap)")
    p.add_argument("--no-log", action="store_true", help="write no log")
    p.add_argument("--rate", type=float, default=500.0, help="loop and DAQ rate [Hz] (default 500)")
    p.add_argument("--seed", type=int, default=DRIVE_SEED,
                   help=f"seed of the random drive profiles (default {DRIVE_SEED}, as in `rig profile` and "
                        "`rig experiment`: the profile previewed is the one played)")
    p.add_argument("--amplitude", type=float, default=None, metavar="M",
                   help="random/sweep drive amplitude [m] (profile default: 10 mm)")
    p.add_argument("--damper", default="automotive",
                   help="damper the controller assumes: a preset (default automotive, the realistic damper the "
                        "virtual plant has; the design studies `delay-margin` and `chapter-tables` default to chapter, "
                        "the chapter's Table 4.5 damper, because they reproduce the chapter's figures), or a `rig identify-damper` result file (damper.json)")
    p.add_argument("--lag-file", default=None, metavar="FILE",
                   help="result of `rig identify-lag` (lag.json): controller I's tau and the loop's coil-lag "
                        "model come from it (default: tau 28 ms and controllers.params.LagParams: 7+12 ms rising, 12+18 ms falling)")
    p.add_argument("--plant-config", default=None, metavar="FILE", help="TOML config for the virtual plant")
    p.add_argument("--sensor-timeout", type=int, default=10, metavar="N",
                   help="missed DAQ samples in a row before SAFE (default 10)")
    p.add_argument("--inject", action="append", default=[], metavar="SPEC",
                   help="fault injection on receive: corrupt:N, dropout:K:N, silence:K (testing)")
    add_live_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(func=run)


COMMAND = CommandSpec("run", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    port = live_port(args)  # a bad --live-port: refused (one line) before anything starts
    cfg = RunConfig(controller=args.controller, profile=args.profile, duration=args.duration,
                    plant=args.plant, clock=args.clock, bus=args.bus,
                    log=None if args.no_log else args.log, rate=args.rate, seed=args.seed,
                    damper=args.damper, plant_config=args.plant_config,
                    amplitude_m=args.amplitude, inject=tuple(args.inject),
                    sensor_timeout=args.sensor_timeout, lag_file=args.lag_file, channel=args.channel,
                    live_port=port)

    from rig.progress import job

    bar = None

    def progress(message: str) -> None:
        if bar is not None:
            bar.note(message)
        elif not args.json:
            print(f"rig run: {message}", file=sys.stderr, flush=True)

    if args.duration is not None and not args.duration > 0:
        raise RigError(f"--duration must be > 0 s, got {args.duration:g}")

    def on_step(step: int, n: int) -> None:
        nonlocal bar
        if bar is None:  # the profile starts playing: one progress line with the ETA (rig.progress)
            bar = job("rig run", total=(n - 1) / args.rate, unit="s", json_mode=args.json)
        bar.update(step / args.rate)

    try:
        summary = execute(cfg, progress, on_step)
    except RigError as exc:
        if args.json:  # still one JSON object, then the one-line error from the CLI
            print(json.dumps({"exit_reason": "refused", "message": str(exc), "ok": False}))
        raise
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
    warn_saturated("rig run", summary.get("saturated", {}))
    if summary["exit_reason"] == "completed":
        return 0
    print(f"rig run: error: {summary['message']}", file=sys.stderr)
    if summary["exit_reason"] == "interrupted":
        return signal_exit_code(summary.get("signal"))
    return EXIT_TRIPPED


def warn_saturated(command: str, saturated: dict, what: str = "frames") -> None:
    """One stderr warning line per saturated signal (DBC range end reached)."""
    if not saturated:
        return
    from rig.wire.codec import Codec

    for line in Codec().saturation_lines(saturated, what):
        print(f"{command}: warning: {line}", file=sys.stderr)


def format_summary(s: dict) -> str:
    """Human summary of a run."""
    lines = [(f"run: {s['controller']} on {s['profile']} ({s['plant']}, {s['clock']}, {s['rate_hz']:g} Hz): "
              f"{s['exit_reason']} ({s['message']}), final mode {s['final_mode']}")]
    lines.append(f"{'corner':6} {'body acc RMS':>13} {'peak':>8} {'defl RMS':>10} {'tyre load RMS':>14} {'peak':>8}")
    for c, m in s["metrics"].items():
        lines.append(f"{c:6} {m['body_accel_rms']:>9.3f} m/s2 {m['body_accel_peak']:>8.2f} "
                     f"{m['deflection_rms'] * 1e3:>7.2f} mm {m['tyre_load_rms']:>12.1f} N {m['tyre_load_peak']:>8.0f}")
    f = s["frames"]
    lat = s["latency"]
    lines.append(f"frames sent {f['sent']['total']}, received {f['received']['total']}, dropped "
                 f"{f['dropped']['total']} ({', '.join(f'{k} {v}' for k, v in f['dropped'].items() if v and k != 'total') or 'none'}), "
                 f"incomplete samples {f['incomplete_samples']}")
    lines.append(f"samples {s['samples']}, missed periods {s['missed_periods']}, deadline misses {s['deadline_misses']}, "
                 f"latency p50 {lat['p50_us']} us p99 {lat['p99_us']} us max {lat['max_us']} us, wall {s['wall_time_s']} s")
    if s.get("log"):
        lines.append(f"log: {s['log']}  (rig report {s['log']})")
    return "\n".join(lines)
