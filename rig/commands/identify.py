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
from typing import Any

from controllers.identification import LAG_DEFINITION
from rig.cli import signal_exit_code
from rig.commands import CommandSpec
from rig.logs.live import add_live_options, live_port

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
    p.add_argument("--no-plots", action="store_true", help="write no PNG plots (the result file and log only)")
    add_live_options(p, "the test (its raw frames and /rig/run records, as logged)")


LAG_HELP = "measure the MR damper's current-to-force time lag on the bench (section 4.4.2.1, Table 4.4)"
LAG_DESCRIPTION = ("Rod at constant velocity (triangle, default 4 mm/s over +-25 mm, or a 0.04 Hz sine); the coil "
                   "current steps 0-0.5-0-1.0-0-1.5-0-2.0-0 A in each stroke. Lag figures: " + LAG_DEFINITION + ".")
DAMPER_HELP = "fit the Bingham parameters a1, a2, a3, cs (eq. 4.32) from constant-current force-velocity tests"
DAMPER_DESCRIPTION = ("Sine rod motion at each of several constant coil currents; F = cs v + (a1 I^2 + a2 I + a3) "
                      "sgn(v) fitted by linear least squares to the settled samples with |v| >= 20 mm/s.")


def _lag_arguments(p: argparse.ArgumentParser) -> None:
    _common(p, "identify-lag.mcap")
    p.add_argument("--repeats", type=int, default=3, metavar="N", help="full test periods (2 strokes each), default 3")
    p.add_argument("--wave", choices=("triangle", "sine"), default="triangle", help="rod motion (default triangle)")
    p.add_argument("--velocity", type=float, default=0.004, metavar="M/S", help="triangle rod speed [m/s] (default 0.004)")
    p.add_argument("--amplitude", type=float, default=0.025, metavar="M", help="rod amplitude [m] (default 0.025)")
    p.add_argument("--hold", type=float, default=0.4, metavar="S", help="hold per current level [s] (default 0.4)")
    p.add_argument("--retries", type=int, default=3, metavar="N",
                   help="repeat rounds for damaged steps (late samples, overruns or gaps the bench reports in "
                        "DAQ_TIMING, answers after the step deadline); steps still damaged, or with a fit "
                        "residual over 4x the median, are excluded and counted (default 3)")
    p.set_defaults(func=run_lag)


def _damper_arguments(p: argparse.ArgumentParser) -> None:
    _common(p, "identify-damper.mcap")
    p.add_argument("--currents", default="0,0.5,1.0,1.5,2.0", metavar="A,A,...", help="coil currents [A] (default 0,0.5,1.0,1.5,2.0)")
    p.add_argument("--frequency", type=float, default=1.5, metavar="HZ", help="rod sine frequency [Hz] (default 1.5)")
    p.add_argument("--amplitude", type=float, default=0.02, metavar="M", help="rod amplitude [m] (default 0.02)")
    p.add_argument("--cycles", type=int, default=3, metavar="N", help="sine cycles per current (default 3)")
    p.set_defaults(func=run_damper)


COMMANDS = (
    CommandSpec("identify-lag", LAG_HELP, _lag_arguments, LAG_DESCRIPTION),
    CommandSpec("identify-damper", DAMPER_HELP, _damper_arguments, DAMPER_DESCRIPTION),
)


def check_args(args, log_path: Path | None = None) -> None:
    """Options that size the test and the log path: refused (one line) before anything is
    built or started (rig.inputs, rig.logs.logfile)."""
    from rig.inputs import MAX_RATE_HZ, MIN_RATE_HZ, check_number
    from rig.logs.logfile import check_log_path

    check_number("--rate", args.rate, MIN_RATE_HZ, MAX_RATE_HZ, "Hz")
    live_port(args)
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


class _Bench:
    """Start (or join) the bench, open the bus and the raw MCAP log, and turn SIGINT/SIGTERM
    into an orderly stop: during a test the session stops at its next frame, leaves the
    damper unpowered and the log is closed with a summary; elsewhere the command stops at
    once (BenchStopped). A plant started here is ended here; one joined with --bus never."""

    def __init__(self, args, log_name: str, kind: str):
        self.args, self.kind = args, kind
        self.log_path = Path(args.log) if args.log else Path(args.out) / log_name
        check_args(args, self.log_path)
        self.stack = ExitStack()
        self.session: Any = None  # the BenchSession, once the bus is open
        self.log: Any = None  # its McapLog
        self.records = 0
        self.signal_t = None  # session time of a SIGINT/SIGTERM

    def __enter__(self) -> _Bench:
        import signal

        from rig.bench.identify import BenchSession
        from rig.bus import open_bus
        from rig.logs.mcaplog import McapLog
        from rig.plant.process import PlantProcess

        stack = self.stack
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                stack.callback(signal.signal, sig, signal.signal(sig, self._on_signal))
            except ValueError:  # not the main thread
                pass
        try:
            args = self.args
            bus_spec = args.bus
            if bus_spec is None:
                print(f"{self.kind}: starting the virtual bench", file=sys.stderr, flush=True)
                plant = stack.enter_context(PlantProcess(model="bench", clock=args.clock, rate=args.rate,
                                                         config=args.config, seed=args.seed,
                                                         channel=getattr(args, "channel", None)))
                bus_spec = plant.bus_spec
            bus = open_bus(bus_spec)
            stack.callback(bus.shutdown)
            config = {k: v for k, v in vars(args).items() if k != "func"}
            # the writer process compresses and writes off this loop's core (rig.logs.writer)
            # it also serves the log's channels to Foxglove with --live (rig.logs.live)
            self.log = McapLog(self.log_path, bus_spec, {"command": self.kind, **config}, process=True,
                               live_port=live_port(args))
            if self.log.live_port is not None:
                from rig.logs.live import announcement

                print(f"{self.kind}: {announcement(self.log.live_port)}", file=sys.stderr, flush=True)
            self.session = BenchSession(bus, rate=args.rate, log=self.log)
        except BaseException:
            stack.close()
            raise
        return self

    def _on_signal(self, signum, _frame) -> None:
        import signal

        from rig.bench.identify import BenchStopped

        name = signal.Signals(signum).name
        if self.session is not None and self.signal_t is None:
            self.signal_t = self.session.now()
        if self.session is not None and self.session.playing:
            self.session.stop_signal = name  # seen at the session's next frame (<= 20 ms)
        else:
            raise BenchStopped(name)

    def play(self, schedule, label: str):
        report, close_bar = _progress(label, self.args.rate, getattr(self.args, "json", False))
        try:
            record = self.session.play(schedule, progress=report)
        finally:
            close_bar()
        self.records += 1
        return record

    def close_log(self, summary: dict) -> None:
        """Close the log (summary record at the session's time, footer); idempotent."""
        if self.log is not None and not self.log.closed:
            s = self.session
            self.log.close({"command": self.kind, "records": self.records,
                            "last_sample_s": s.last_sample_t if s else None,
                            "samples_answered": s.samples_answered if s else 0,
                            "frames_sent": s.frames_sent if s else 0, "frames_received": s.frames_received if s else 0,
                            "saturated": s.codec.saturated if s else {},
                            **({"signal_s": self.signal_t} if self.signal_t is not None else {}), **summary},
                           t=s.now() if s else 0.0)
            from rig.commands.run import warn_saturated

            warn_saturated(self.kind, s.codec.saturated if s else {})
            print(f"{self.kind}: raw log {self.log_path}", file=sys.stderr, flush=True)

    def __exit__(self, exc_type, exc, tb) -> bool:  # type: ignore[exit-return]  # False: exceptions propagate
        from rig.bench.identify import BenchStopped

        try:
            if exc is not None and self.session is not None:
                self.session.leave_safe()
            if isinstance(exc, BenchStopped):
                self.close_log({"completed": False, "stopped_by": exc.signame})
            elif exc is not None:
                self.close_log({"completed": False, "error": " ".join(str(exc).split())[:300]})
            else:
                self.close_log({"completed": True})
        finally:
            self.stack.close()
        return False


def _stopped(kind: str, exc) -> int:
    print(f"rig {kind}: {exc}; the bench was left with the damper unpowered, log closed", file=sys.stderr)
    return signal_exit_code(exc.signame)


def run_lag(args) -> int:
    check_args(args, Path(args.log) if args.log else None)
    from rig.bench.identify import BenchStopped

    try:
        return _run_lag(args)
    except BenchStopped as exc:
        return _stopped("identify-lag", exc)


def _run_lag(args) -> int:
    import numpy as np

    from rig.bench.identify import (
        DAMAGE_REASONS,
        DEAD_TIME_OUTLIER_S,
        RESIDUAL_OUTLIER,
        analyse_lag_record,
        lag_calibration,
        lag_result,
        lag_table,
        plot_lag_steps,
        step_damage,
    )
    from rig.bench.schedule import lag_repeat_schedule, lag_test_schedule
    from rig.errors import ConfigError, RigError

    started = time.monotonic()
    if args.retries < 0:
        raise ConfigError("--retries must be >= 0")
    schedule = lag_test_schedule(rate=args.rate, velocity=args.velocity, amplitude=args.amplitude,
                                 repeats=args.repeats, hold=args.hold, wave=args.wave)
    print(f"identify-lag: {len(schedule.steps)} steps over {schedule.duration:.1f} s of bench time",
          file=sys.stderr, flush=True)
    rounds = []  # (record, schedule, timing damage per step)
    with _Bench(args, "identify-lag.mcap", "identify-lag") as bench:
        record = bench.play(schedule, "identify-lag")
        rounds.append((record, schedule, step_damage(record, schedule, None)))
        for r in range(1, args.retries + 1):
            _, sched_prev, damage = rounds[-1]
            again = sorted({max(e.current_from, e.current_to) for e, why in zip(sched_prev.steps, damage) if why})
            if not again:
                break
            n_bad = sum(bool(w) for w in damage)
            print(f"identify-lag: {n_bad} damaged step(s) ({_reasons_text(damage)}); repeating the "
                  f"{', '.join(f'0-{c:.1f}-0 A' for c in again)} steps (round {r})", file=sys.stderr, flush=True)
            rep = lag_repeat_schedule(tuple(again), rate=args.rate, velocity=args.velocity, hold=args.hold,
                                      amplitude=args.amplitude)
            rec = bench.play(rep, f"identify-lag repeat {r}")
            rounds.append((rec, rep, step_damage(rec, rep, None)))
        timing = _timing_summary(rounds)
        bench.close_log({"completed": True, **timing})
    # analysis (the bench is released, the log closed)
    cal = lag_calibration(*rounds[0], more=rounds[1:])
    entries = []  # (round, record, event, step, reasons)
    failures: dict[str, str] = {}  # label -> the first step's reason it could not be fitted
    no_fit: list[dict] = []
    for r, (rec, sched, damage) in enumerate(rounds):
        for event, step, why in zip(sched.steps, analyse_lag_record(rec, sched, cal, strict=False), damage):
            if isinstance(step, str):
                failures.setdefault(_label(event), step)
                no_fit.append({"label": _label(event), "round": r, "t_s": round(event.sample / args.rate, 4),
                               "reasons": sorted(set(why) | {"no_fit"}), "t63_s": None, "residual_n": None})
                continue
            entries.append([r, rec, event, step, list(why)])
    fitted_labels = {e[3].label for e in entries if not e[4]}
    for label, reason in failures.items():
        if label not in fitted_labels:  # nothing else to report for it: say why
            raise RigError(reason)
    main_res = [e[3].fit_rms * abs(e[3].force_change) for e in entries if e[0] == 0 and not e[4]]
    all_res = [e[3].fit_rms * abs(e[3].force_change) for e in entries]
    median = float(np.median(main_res or all_res))
    for e in entries:
        step = e[3]
        if median > 0 and step.fit_rms * abs(step.force_change) > RESIDUAL_OUTLIER * median:
            e[4].append("residual")
    by_label: dict[str, list] = {}
    for e in entries:
        if not e[4]:
            by_label.setdefault(e[3].label, []).append(e)
    for group in by_label.values():
        if len(group) >= 3:
            median_dead = float(np.median([e[3].dead_time for e in group]))
            for e in group:
                if abs(e[3].dead_time - median_dead) > DEAD_TIME_OUTLIER_S:
                    e[4].append("dead_time_outlier")
    good = [e for e in entries if not e[4]]
    bad = [e for e in entries if e[4]]
    labels = {e[3].label for e in entries}
    missing = sorted(labels - {e[3].label for e in good})
    if missing:
        raise RigError(f"every step of {', '.join(missing)} was damaged after {args.retries} repeat round(s) "
                       f"({_reasons_text([e[4] for e in bad])}); the bench's timing is too poor for a lag figure "
                       "(a lighter load, --retries, or --clock lockstep on the virtual bench)")
    steps = [e[3] for e in good]
    result = lag_result(steps, args.rate, args.repeats)
    reasons: dict[str, int] = {}
    for why_list in [e[4] for e in bad] + [d["reasons"] for d in no_fit]:
        for why in why_list:
            reasons[why] = reasons.get(why, 0) + 1
    result["excluded_steps"] = {
        "count": len(bad) + len(no_fit),
        "reasons": reasons,
        "repeat_rounds": len(rounds) - 1,
        "meaning": {k: DAMAGE_REASONS[k] for k in reasons},
        "steps": [{"label": e[3].label, "round": e[0], "t_s": round(e[2].sample / args.rate, 4), "reasons": e[4],
                   "t63_s": e[3].t63, "residual_n": e[3].fit_rms * abs(e[3].force_change)} for e in bad] + no_fit,
    }
    result["timing"] = timing
    result["lost_samples"] = int(sum(rec.lost for rec, _, _ in rounds))
    result["log"] = str(bench.log_path)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result_path = out / "lag.json"
    result_path.write_text(json.dumps(result, indent=2))
    plots = [] if args.no_plots else plot_lag_steps([(e[1], e[2], e[3]) for e in good], out)
    result["plots"] = [str(p) for p in plots]
    result["result_file"] = str(result_path)
    if args.json:
        print(json.dumps({k: result[k] for k in ("definition", "transitions", "lag_model", "tau_s", "rise_t63_s",
                                                   "fall_t63_s", "excluded_steps", "timing", "lost_samples",
                                                   "result_file", "plots", "log")}))
    else:
        print(f"Response lag of the MR damper (mean ± std over {args.repeats} repeats x 2 strokes, damaged steps "
              f"repeated or excluded)")
        print(f"Definition: {LAG_DEFINITION}")
        print(lag_table(result["transitions"]))
        model = result["lag_model"]
        print(f"lag model: rise {model['dead_time_rise'] * 1e3:.1f} ms dead + {model['time_constant_rise'] * 1e3:.1f} ms, "
              f"fall {model['dead_time_fall'] * 1e3:.1f} ms dead + {model['time_constant_fall'] * 1e3:.1f} ms; "
              f"tau for controller I = {result['tau_s'] * 1e3:.1f} ms")
        ex = result["excluded_steps"]
        print(f"excluded steps: {ex['count']}" + (f" ({', '.join(f'{k} {v}' for k, v in sorted(ex['reasons'].items()))}), "
                                                  f"{ex['repeat_rounds']} repeat round(s)" if ex["count"] else "")
              + f"; plant late samples {timing['late_samples']}, overruns {timing['overruns']}, "
                f"lost samples {result['lost_samples']}")
        print(f"result file: {result_path} (rig run --lag-file {result_path})" + (f"; plots in {out}" if plots else ""))
    print(f"identify-lag: done in {time.monotonic() - started:.1f} s", file=sys.stderr)
    return 0


def _label(event) -> str:
    from controllers.identification import StepLag

    return StepLag(event.current_from, event.current_to, 0, 0, 0, 0, 0, 0, 0).label


def _reasons_text(damage) -> str:
    counts: dict[str, int] = {}
    for why in damage:
        for w in why:
            counts[w] = counts.get(w, 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"


def _timing_summary(rounds) -> dict:
    """The bench's timing over the played records: the plant's late samples and overruns
    (DAQ_TIMING), our answer latency, lost samples."""
    import numpy as np

    late = overruns = 0
    lat = []
    for rec, _, _ in rounds:
        _, _, total, over = rec.late_samples()
        late += total
        overruns += over
        if rec.answer_latency is not None:
            lat.append(rec.answer_latency[np.isfinite(rec.answer_latency)])
    lat_all = np.concatenate(lat) if lat else np.array([])
    reports = sum(len(rec.timing) for rec, _, _ in rounds)
    return {
        "late_samples": int(late),
        "overruns": int(overruns),
        "timing_reports": int(reports),
        "answer_latency_ms": ({"p50": float(np.percentile(lat_all, 50) * 1e3),
                               "p99": float(np.percentile(lat_all, 99) * 1e3),
                               "max": float(lat_all.max() * 1e3)} if lat_all.size else None),
    }


def run_damper(args) -> int:
    check_args(args, Path(args.log) if args.log else None)
    from rig.bench.identify import BenchStopped

    try:
        return _run_damper(args)
    except BenchStopped as exc:
        return _stopped("identify-damper", exc)


def _run_damper(args) -> int:
    from controllers.identification import fit_bingham
    from rig.bench.identify import damper_result, force_velocity_data, plot_force_velocity
    from rig.bench.schedule import force_velocity_schedule
    from rig.errors import ConfigError, RigError

    try:
        currents = tuple(float(c) for c in args.currents.split(","))
    except ValueError:
        raise ConfigError(f"--currents: expected comma-separated numbers, got {args.currents!r}") from None
    schedule = force_velocity_schedule(rate=args.rate, currents=currents, frequency=args.frequency,
                                       amplitude=args.amplitude, cycles=args.cycles)
    with _Bench(args, "identify-damper.mcap", "identify-damper") as bench:
        record = bench.play(schedule, "identify-damper")
        timing = _timing_summary([(record, schedule, None)])
        bench.close_log({"completed": True, **timing})
    log_path = bench.log_path
    if record.stopped_following is not None or record.failsafe_at:
        what = (f"the shaker stopped following the drive at t={record.stopped_following / args.rate:.2f} s"
                if record.stopped_following is not None else
                f"the damper driver went fail-safe at t={record.failsafe_at[0] / args.rate:.2f} s")
        raise RigError(f"{what} (our commands paused longer than its watchdog); no fit reported, run it again")
    vel, cur, frc = force_velocity_data(record, schedule)
    try:
        fit = fit_bingham(vel, cur, frc)
    except ValueError as exc:
        raise RigError(f"cannot fit the Bingham model: {exc}") from None
    if abs(fit.a1 * max(currents) ** 2 + fit.a2 * max(currents)) < 10.0:
        raise RigError("force did not respond to the coil current (controllable force < 10 N); no fit reported")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot = None if args.no_plots else plot_force_velocity(vel, cur, frc, fit, out / "force_velocity.png")
    result = damper_result(fit, currents)
    result.update({"plot": str(plot) if plot else None, "log": str(log_path), "timing": timing,
                   "lost_samples": int(record.lost)})
    result_path = out / "damper.json"
    result_path.write_text(json.dumps(result, indent=2))
    result["result_file"] = str(result_path)
    if args.json:
        print(json.dumps(result))
    else:
        print("Bingham fit (eq. 4.32): F = cs v + (a1 I^2 + a2 I + a3) sgn(v)")
        print(f"  cs = {fit.cs:9.2f} N s/m\n  a1 = {fit.a1:9.2f} N/A^2\n  a2 = {fit.a2:9.2f} N/A\n  a3 = {fit.a3:9.2f} N")
        print(f"  identified over {result['i_min']:g}..{result['i_max']:g} A")
        print(f"  fit quality: R^2 = {fit.r_squared:.5f}, RMS residual {fit.rms_residual:.1f} N over {fit.samples} samples")
        if plot:
            print(f"  plot: {plot}")
        print(f"  result file: {result_path} (rig run --damper {result_path})")
    return 0
