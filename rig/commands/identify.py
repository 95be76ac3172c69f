"""`rig identify-lag` and `rig identify-damper`: bench identification of the MR damper.

Without --bus each command starts the virtual bench itself (`rig plant --model bench`, with
--config for its lag and Bingham values); with --bus it joins a bench already on that bus.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from controllers.identification import LAG_DEFINITION

BUS_HELP = ("join a bench on this bus INTERFACE:CHANNEL (e.g. socketcan:can0); default: start the "
            "virtual bench (`rig plant --model bench`) on a fresh virtual-bus channel")


def _common(p: argparse.ArgumentParser, default_log: str) -> None:
    p.add_argument("--bus", default=None, metavar="INTERFACE:CHANNEL", help=BUS_HELP)
    p.add_argument("--channel", default=None, metavar="NAME",
                   help="rigvbus channel of the virtual bench started here (default: a fresh name); "
                        "`python -m can.logger -i rigvbus -c NAME` then records the test")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="TOML config for the virtual bench when it is started here ([lag], [damper] keys; README 'Plant')")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="clock of the virtual bench started here (default lockstep)")
    p.add_argument("--rate", type=float, default=500.0, metavar="HZ", help="sample rate [Hz] (default 500)")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="sensor-noise seed of the virtual bench")
    p.add_argument("--out", default="out/identify", metavar="DIR", help="directory for plots and the result file (default out/identify)")
    p.add_argument("--log", default=None, metavar="FILE.mcap", help=f"raw MCAP log of the test (default DIR/{default_log})")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify-lag",
        help="measure the MR damper's current-to-force time lag on the bench (seed 4.4.2.1, Table 4.4)",
        description="Rod at constant velocity (triangle, default 4 mm/s over +-25 mm, or a 0.04 Hz sine); the coil "
                    "current steps 0-0.5-0-1.0-0-1.5-0-2.0-0 A in each stroke. Lag figures: " + LAG_DEFINITION + ".",
    )
    _common(p, "identify-lag.mcap")
    p.add_argument("--repeats", type=int, default=3, metavar="N", help="full test periods (2 strokes each), default 3")
    p.add_argument("--wave", choices=("triangle", "sine"), default="triangle", help="rod motion (default triangle)")
    p.add_argument("--velocity", type=float, default=0.004, metavar="M/S", help="triangle rod speed [m/s] (default 0.004)")
    p.add_argument("--amplitude", type=float, default=0.025, metavar="M", help="rod amplitude [m] (default 0.025)")
    p.add_argument("--hold", type=float, default=0.4, metavar="S", help="hold per current level [s] (default 0.4)")
    p.set_defaults(func=run_lag)

    p = subparsers.add_parser(
        "identify-damper",
        help="fit the Bingham parameters a1, a2, a3, cs (eq. 4.32) from constant-current force-velocity tests",
        description="Sine rod motion at each of several constant coil currents; F = cs v + (a1 I^2 + a2 I + a3) sgn(v) "
                    "fitted by linear least squares to the settled samples with |v| >= 20 mm/s.",
    )
    _common(p, "identify-damper.mcap")
    p.add_argument("--currents", default="0,0.5,1.0,1.5,2.0", metavar="A,A,...", help="coil currents [A] (default 0,0.5,1.0,1.5,2.0)")
    p.add_argument("--frequency", type=float, default=1.5, metavar="HZ", help="rod sine frequency [Hz] (default 1.5)")
    p.add_argument("--amplitude", type=float, default=0.02, metavar="M", help="rod amplitude [m] (default 0.02)")
    p.add_argument("--cycles", type=int, default=3, metavar="N", help="sine cycles per current (default 3)")
    p.set_defaults(func=run_damper)


def check_args(args, log_path: Path | None = None) -> None:
    """Options that size the test and the log path: refused (one line) before anything is
    built or started (rig.inputs, rig.logfile)."""
    from rig.inputs import MAX_RATE_HZ, MIN_RATE_HZ, check_number
    from rig.logfile import check_log_path

    check_number("--rate", args.rate, MIN_RATE_HZ, MAX_RATE_HZ, "Hz")
    if log_path is not None:
        check_log_path(log_path)


def _progress(label: str, rate: float, json_mode: bool = False):
    """(callback(k, n) of BenchSession.play, close()): one progress line with the ETA, in
    seconds of the test schedule (rig.progress)."""
    from rig.progress import job

    bar: list = []

    def report(k: int, n: int) -> None:
        if not bar:
            bar.append(job(label, total=n / rate, unit="s", json_mode=json_mode))
        bar[0].update(k / rate)

    def close() -> None:
        if bar:
            bar[0].close()

    return report, close


def _play(args, schedule, log_name: str, kind: str):
    """Start (or join) the bench, play the schedule with a raw MCAP log; returns the record."""
    from rig.bus import open_bus
    from rig.identify import BenchSession
    from rig.mcaplog import McapLog
    from rig.virtual_rig import PlantProcess

    out = Path(args.out)
    log_path = Path(args.log) if args.log else out / log_name
    check_args(args, log_path)
    with ExitStack() as stack:
        bus_spec = args.bus
        if bus_spec is None:
            print(f"{kind}: starting the virtual bench", file=sys.stderr, flush=True)
            plant = stack.enter_context(PlantProcess(model="bench", clock=args.clock, rate=args.rate,
                                                     config=args.config, seed=args.seed,
                                                     channel=getattr(args, "channel", None)))
            bus_spec = plant.bus_spec
        bus = open_bus(bus_spec)
        stack.callback(bus.shutdown)
        config = {k: v for k, v in vars(args).items() if k != "func"}
        # the writer process compresses and writes off this loop's core (rig.logwriter)
        log = McapLog(log_path, bus_spec, {"command": kind, **config}, process=True)
        record = session = None
        report, close_bar = _progress(kind, args.rate, getattr(args, "json", False))
        try:
            session = BenchSession(bus, rate=args.rate, log=log)
            record = session.play(schedule, progress=report)
        finally:
            close_bar()
            saturated = session.codec.saturated if session is not None else {}
            log.close({"kind": kind, "completed": record is not None, "saturated": saturated})
        from rig.commands.run import warn_saturated

        warn_saturated(kind, saturated)
    print(f"{kind}: raw log {log_path}", file=sys.stderr)
    return record, log_path


def run_lag(args) -> int:
    check_args(args, Path(args.log) if args.log else None)
    from rig.bench_schedule import lag_test_schedule
    from rig.identify import analyse_lag_record, lag_result, lag_table, plot_lag_steps

    started = time.monotonic()
    schedule = lag_test_schedule(rate=args.rate, velocity=args.velocity, amplitude=args.amplitude,
                                 repeats=args.repeats, hold=args.hold, wave=args.wave)
    print(f"identify-lag: {len(schedule.steps)} steps over {schedule.duration:.1f} s of bench time",
          file=sys.stderr, flush=True)
    record, log_path = _play(args, schedule, "identify-lag.mcap", "identify-lag")
    steps = analyse_lag_record(record, schedule)
    result = lag_result(steps, args.rate, args.repeats)
    result["lost_samples"] = record.lost
    result["log"] = str(log_path)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result_path = out / "lag.json"
    result_path.write_text(json.dumps(result, indent=2))
    plots = plot_lag_steps(record, schedule, steps, out)
    result["plots"] = [str(p) for p in plots]
    result["result_file"] = str(result_path)
    if args.json:
        print(json.dumps({k: result[k] for k in ("definition", "transitions", "lag_model", "tau_s", "rise_t63_s",
                                                   "fall_t63_s", "lost_samples", "result_file", "plots", "log")}))
    else:
        print(f"Response lag of the MR damper (mean ± std over {args.repeats} repeats x 2 strokes)")
        print(f"Definition: {LAG_DEFINITION}")
        print(lag_table(result["transitions"]))
        model = result["lag_model"]
        print(f"lag model: rise {model['dead_time_rise'] * 1e3:.1f} ms dead + {model['time_constant_rise'] * 1e3:.1f} ms, "
              f"fall {model['dead_time_fall'] * 1e3:.1f} ms dead + {model['time_constant_fall'] * 1e3:.1f} ms; "
              f"tau for controller I = {result['tau_s'] * 1e3:.1f} ms")
        print(f"result file: {result_path} (rig run --lag-file {result_path}); plots in {out}")
    print(f"identify-lag: done in {time.monotonic() - started:.1f} s", file=sys.stderr)
    return 0


def run_damper(args) -> int:
    check_args(args, Path(args.log) if args.log else None)
    from controllers.identification import fit_bingham
    from rig.bench_schedule import force_velocity_schedule
    from rig.errors import ConfigError
    from rig.identify import force_velocity_data, plot_force_velocity

    try:
        currents = tuple(float(c) for c in args.currents.split(","))
    except ValueError:
        raise ConfigError(f"--currents: expected comma-separated numbers, got {args.currents!r}") from None
    schedule = force_velocity_schedule(rate=args.rate, currents=currents, frequency=args.frequency,
                                       amplitude=args.amplitude, cycles=args.cycles)
    record, log_path = _play(args, schedule, "identify-damper.mcap", "identify-damper")
    vel, cur, frc = force_velocity_data(record, schedule)
    try:
        fit = fit_bingham(vel, cur, frc)
    except ValueError as exc:
        from rig.errors import RigError

        raise RigError(f"cannot fit the Bingham model: {exc}") from None
    if abs(fit.a1 * max(currents) ** 2 + fit.a2 * max(currents)) < 10.0:
        from rig.errors import RigError

        raise RigError("force did not respond to the coil current (controllable force < 10 N); no fit reported")
    out = Path(args.out)
    plot = plot_force_velocity(vel, cur, frc, fit, out / "force_velocity.png")
    result = {"kind": "rig.identify-damper", "cs": fit.cs, "a1": fit.a1, "a2": fit.a2, "a3": fit.a3,
              "r_squared": fit.r_squared, "rms_residual_n": fit.rms_residual, "samples": fit.samples,
              "currents_a": list(currents), "plot": str(plot), "log": str(log_path)}
    (out / "damper.json").write_text(json.dumps(result, indent=2))
    if args.json:
        print(json.dumps(result))
    else:
        print("Bingham fit (eq. 4.32): F = cs v + (a1 I^2 + a2 I + a3) sgn(v)")
        print(f"  cs = {fit.cs:9.2f} N s/m\n  a1 = {fit.a1:9.2f} N/A^2\n  a2 = {fit.a2:9.2f} N/A\n  a3 = {fit.a3:9.2f} N")
        print(f"  fit quality: R^2 = {fit.r_squared:.5f}, RMS residual {fit.rms_residual:.1f} N over {fit.samples} samples")
        print(f"  plot: {plot}")
    return 0
