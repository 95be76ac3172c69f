"""One closed-loop run, end to end: profile (checked before anything starts), controllers,
virtual rig or an existing bus, MCAP log, the loop, and the summary `rig run --json` prints.

Used by `rig run`, `rig experiment` and scripts/bench_loop.py.
"""
from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rig import CORNERS
from rig.errors import RigError
from rig.loop import rt

if TYPE_CHECKING:
    import can

    from rig.logs.mcaplog import McapLog
    from rig.logs.metrics import RunningMetrics
    from rig.loop.shell import LoopResult, RigLoop
    from rig.plant.process import PlantProcess

PLANT_CORNERS = {"quarter": ("FL",), "full": CORNERS}

HISTORY_MAX_S = 600.0
"""Longest profile whose per-sample history a run keeps by default (about 330 MB at 500 Hz
as Python lists); longer runs report running rms/peak figures, constant memory."""

POST_DISP_MARGIN_M = 0.003
"""The loop's post displacement trip sits this far above the profile stroke (rig.profiles.drive.
PostLimits.stroke_m, 100 mm): 60x the post LVDT noise (0.05 mm std) plus the servo's tracking
error on a legal drive, so a profile exactly at the stroke never trips on noise; and below the
shaker's own feedback interlock (105 mm), so the loop ramps down before the shaker latches."""
POST_DISP_LIMIT_M = 0.100 + POST_DISP_MARGIN_M


@dataclass
class RunConfig:
    """Everything that defines a run. Times in s, rate in Hz, currents in A."""

    controller: str = "I"
    profile: str = "random"
    duration: float | None = 20.0
    plant: str = "quarter"
    clock: str = "lockstep"
    bus: str | None = None
    log: str | None = None
    rate: float = 500.0
    seed: int = 1
    damper: str = "automotive"
    plant_config: str | None = None
    plant_seed: int | None = None
    amplitude_m: float | None = None
    realtime_setup: bool | None = None
    cpu: int | None = None
    inject: tuple[str, ...] = ()
    profile_options: dict = field(default_factory=dict)
    law_options: dict = field(default_factory=dict)
    lag_file: str | None = None
    plant_rt: bool = False
    sensor_timeout: int = 10
    start_timeout: float = 10.0
    max_duration: float | None = None
    channel: str | None = None
    keep_history: bool | None = None
    """Keep the per-sample RUN history (metrics with settling times, history_out); None: for
    profiles up to HISTORY_MAX_S, running statistics (rig.logs.metrics.RunningMetrics) beyond."""
    live_port: int | None = None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["inject"] = list(self.inject)
        return d


def git_revision() -> str:
    """Short git revision of the working tree (``unknown`` outside git), ``+dirty`` if modified."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (rev or "unknown") + ("+dirty" if dirty else "")


def build_profile(cfg: RunConfig):
    """The drive profile, checked against the post limits (ProfileError names the limit)."""
    from rig.profiles.drive import make_profile

    options = dict(cfg.profile_options)
    if cfg.amplitude_m is not None:
        options["amplitude_m"] = cfg.amplitude_m
    return make_profile(cfg.profile, duration=cfg.duration, rate=cfg.rate, seed=cfg.seed, **options)


def lag_settings(cfg: RunConfig):
    """(law options, coil-lag model) for a run: from the `rig identify-lag` result file when
    one is given (controller I's tau = its tau_s; the loop's current belief = its lag model),
    else the defaults. RigError (one line) for a file that is not such a result."""
    from controllers.params import LagParams

    if cfg.lag_file is None:
        return dict(cfg.law_options), None
    from rig.bench.identify import load_lag_result

    data = load_lag_result(cfg.lag_file)
    try:
        lag = LagParams(**{k: float(v) for k, v in data["lag_model"].items()})
    except (TypeError, ValueError) as exc:
        raise RigError(f"lag file {cfg.lag_file}: bad lag_model: {exc}") from None
    options = dict(cfg.law_options)
    if cfg.controller in ("I", "smc"):
        options.setdefault("tau", float(data["tau_s"]))
    return options, lag


def check_inputs(cfg: RunConfig) -> None:
    """Everything a run reads, checked with bounds before any big allocation or process
    (rig.inputs): options that size the run, fault-injection specs, the plant config (TOML)
    and the lag file (JSON). The drive CSV is checked as it is read (rig.profiles.drive.load_csv).
    RigError (one line) for the first fault."""
    from rig.bus.faults import parse_inject
    from rig.inputs import check_run_options, load_lag_result

    check_run_options(duration=cfg.duration, rate=cfg.rate, sensor_timeout=cfg.sensor_timeout)
    for spec in cfg.inject:
        parse_inject(spec)
    if cfg.plant_config is not None:
        from rig.config import load_toml

        load_toml(cfg.plant_config)  # the plant checks its keys; the file itself is checked here
    if cfg.lag_file is not None:
        load_lag_result(cfg.lag_file)  # read with bounds, parsed and its kind checked


def build_core(cfg: RunConfig, codec=None):
    """(LoopCore, DriveProfile, controls) for a run config, encoding with ``codec`` (a new
    rig.wire.codec.Codec when None). Deterministic: the same config gives the same core
    (rig.loop.replay relies on it). ProfileError / RigError when refused."""
    if cfg.plant not in PLANT_CORNERS:
        raise RigError(f"unknown plant {cfg.plant!r}; expected quarter or full")
    profile = build_profile(cfg)  # first: a bad drive file is refused before the controllers load
    from rig.loop.control import build_controls
    from rig.loop.core import CoreConfig, LoopCore
    from rig.loop.safety import SafetyLimits

    law_options, lag = lag_settings(cfg)
    try:
        controls = build_controls(cfg.controller, cfg.plant, cfg.rate, cfg.damper, lag=lag,
                                  law_options=law_options)
    except ValueError as exc:
        raise RigError(str(exc)) from None
    active = PLANT_CORNERS[cfg.plant]
    if not hasattr(controls, "step_all"):  # a whole-car controller drives all four corners
        controls = [c if corner in active else None for corner, c in zip(CORNERS, controls)]

    def periods(seconds: float) -> int:
        return max(1, int(round(seconds * cfg.rate)))

    limits = SafetyLimits(sensor_timeout=cfg.sensor_timeout, status_timeout=periods(0.1),
                          arm_periods=periods(0.05), ramp_periods=periods(0.5),
                          post_disp_max=POST_DISP_LIMIT_M)
    if codec is None:
        from rig.wire.codec import Codec

        codec = Codec()
    config = CoreConfig(rate=cfg.rate, limits=limits, clock=cfg.clock, start_timeout=cfg.start_timeout)
    core = LoopCore(profile.x, controls, config, idle_current=0.0, codec=codec)
    return core, profile, controls


def execute(cfg: RunConfig, progress: Callable[[str], None] | None = None,
            on_step: Callable[[int, int], None] | None = None,
            history_out: dict | None = None) -> dict:
    """Run one experiment and return its summary dict (see :func:`summarise`); the RUN
    time series go into ``history_out`` when given.

    Raises RigError (one line) for anything refused before the run starts: bad controller,
    over-limit profile, plant that will not start, bus that will not open.
    """
    if cfg.clock not in ("realtime", "lockstep"):
        raise RigError(f"unknown clock {cfg.clock!r}; expected realtime or lockstep")
    check_inputs(cfg)  # bounds on every option and input file: refused before anything is built (or imported)
    from rig.logs.logfile import LogTarget
    from rig.loop.shell import SignalStop

    target = LogTarget(cfg.log) if cfg.log is not None else None  # a --log that cannot be written: refused now
    core, profile, controls = build_core(cfg)  # a bad profile is refused here, before any process starts
    keep_history = cfg.keep_history
    if keep_history is None:
        keep_history = profile.duration_s <= HISTORY_MAX_S or history_out is not None
    run = _Run(cfg, target, progress or (lambda _m: None))
    with SignalStop() as stopper:
        try:
            run.join()
            run.attach(core, profile, controls, on_step, keep_history)
            run.play(stopper, profile)
            return run.finish(profile, stopper, history_out)
        finally:
            run.release()


class _Run:
    """What one run holds, phase by phase (:func:`execute`): the plant it started (if any),
    the bus, the loop and the log; :meth:`release` lets go of each whatever happened."""

    def __init__(self, cfg: RunConfig, target, say: Callable[[str], None]) -> None:
        self.cfg, self.target, self.say = cfg, target, say
        self.plant: PlantProcess | None = None
        self.plant_code: int | None = None
        self.bus: can.BusABC | None = None
        self.bus_spec = ""
        self.loop: RigLoop | None = None
        self.log: McapLog | None = None
        self.result: LoopResult | None = None
        self.running: RunningMetrics | None = None
        self.rt_info: dict = {}

    def join(self) -> None:
        """Start the virtual plant on a fresh channel, or join the given bus."""
        from rig.bus import open_bus, tune_for_lockstep
        from rig.plant.process import PlantProcess

        cfg = self.cfg
        if cfg.bus is None:
            self.say(f"starting virtual plant ({cfg.plant}, {cfg.clock})")
            self.plant = plant = PlantProcess(cfg.plant, cfg.clock, rate=cfg.rate, config=cfg.plant_config,
                                              seed=cfg.plant_seed, channel=cfg.channel)
            self.bus_spec = plant.bus_spec
            # on the bus before the plant: every frame it sends is ours to count (those
            # before the loop starts are discarded_at_start), none is lost unseen
            self.bus = open_bus(self.bus_spec)
            plant.start()
            if cfg.plant_rt:  # benchmark: plant on its own CPU at a FIFO priority below the loop's
                cpus = sorted(os.sched_getaffinity(0))
                assert plant.pid is not None  # started
                prep = rt.setup_process(plant.pid, cpus[0] if len(cpus) > 1 else None, 40)
                self.rt_info["plant"] = prep.as_dict()
                for notice in prep.notices:
                    print(f"rig run: notice: {notice}", file=sys.stderr)
        else:
            self.bus_spec = cfg.bus
            self.bus = open_bus(self.bus_spec)
        if cfg.clock == "lockstep":
            tune_for_lockstep(self.bus)
        if cfg.inject:
            from rig.bus.faults import FaultyBus
            self.bus = FaultyBus(self.bus, cfg.inject, rate=cfg.rate)  # type: ignore[assignment]  # a BusABC by duck typing

    def attach(self, core, profile, controls, on_step, keep_history: bool) -> None:
        """The loop on the bus, and its log (through the writer process, which also serves --live)."""
        from rig.logs.mcaplog import McapLog
        from rig.loop.control import fingerprint
        from rig.loop.shell import LoopOptions, RigLoop

        cfg = self.cfg
        if not keep_history:
            from rig.logs.metrics import RunningMetrics

            self.running = RunningMetrics(PLANT_CORNERS[cfg.plant], profile.n)
        options = LoopOptions(max_duration=cfg.max_duration, on_progress=on_step,
                              keep_history=keep_history, running_metrics=self.running)
        assert self.bus is not None  # joined
        self.loop = loop = RigLoop(self.bus, core, options, None, self.plant.alive if self.plant else None)
        if self.target is not None or cfg.live_port is not None:
            meta = {"config": cfg.as_dict(), "bus": self.bus_spec, "controller": cfg.controller,
                    "profile": profile.metadata, "plant": cfg.plant, "clock": cfg.clock,
                    "rate_hz": cfg.rate, "git_revision": git_revision(),
                    "laws": [c.law.describe() if c is not None else None for c in controls],
                    "fingerprint": fingerprint(controls)}
            self.log = log = McapLog(self.target.prepare() if self.target is not None else None, self.bus_spec,
                                     _jsonable(meta), start_time=loop.now(), process=True,
                                     live_port=cfg.live_port)
            loop.log = log
            if log.live_port is not None:
                from rig.logs.live import announcement

                self.say(announcement(log.live_port))

    def play(self, stopper, profile) -> None:
        """The loop, on a real-time CPU set-up when the clock is real time; then the frames
        still arriving, logged (bounded)."""
        cfg, loop = self.cfg, self.loop
        assert loop is not None  # attached
        want_rt = cfg.realtime_setup if cfg.realtime_setup is not None else cfg.clock == "realtime"
        report = None
        if want_rt:
            report = rt.setup_realtime(cfg.cpu if cfg.cpu is not None else rt.default_cpu())
            self.rt_info.update(report.as_dict())
            for notice in report.notices:
                print(f"rig run: notice: {notice}", file=sys.stderr)
        self.say(f"running {cfg.controller} on {cfg.profile} for {profile.duration_s:.1f} s on {self.bus_spec}")
        stopper.attach(loop)
        self.result = loop.run()
        stopper.detach()  # from here on the run ends by itself within about a second
        end_bus_time = loop.now()
        if report is not None:
            rt.restore_scheduler(report)
        if self.plant is not None:
            # our plant: stop it, then log what it sent until it went quiet (bounded)
            self.plant_code = self.plant.stop(grace=3.0, cleanup=False)  # its exit line: frames sent
            loop.drain(0.02, limit=1.0)
        else:
            # a plant we did not start streams on: log only what is already queued from
            # before the run ended; never wait for the bus to go quiet
            loop.drain(0.0, limit=0.2, until=end_bus_time)

    def finish(self, profile, stopper, history_out: dict | None) -> dict:
        """The summary; the log closed with it and put in place (a failed run never replaces
        an existing log; a log that cannot be completed makes a completed run a log_error)."""
        loop, log, plant, target, result = self.loop, self.log, self.plant, self.target, self.result
        assert loop is not None and result is not None  # played
        summary = summarise(self.cfg, result, profile, self.bus_spec, self.rt_info)
        if log is not None and log.live_port is not None:
            from rig.logs.live import live_url

            summary["live"] = {"url": live_url(log.live_port), "port": log.live_port}
        if self.running is not None:
            summary["metrics"] = self.running.result()
            summary["run_samples"] = self.running.n
            summary["metrics_from"] = "running statistics (no per-sample history)"
        if plant is not None:
            summary["plant_process"] = {"exit_code": self.plant_code, "frames_sent": plant.frames_sent(),
                                        "report": plant.report_line()}
        if stopper.late:
            summary["late_signal"] = stopper.late
        if history_out is not None:
            history_out.update(result.history)
        if log is not None and not log.closed:
            try:
                log.close(summary=summary, t=loop.now())
            except (OSError, ValueError) as exc:
                log.abandon()
                why = f"log write error: cannot write log {log.path}: {getattr(exc, 'strerror', None) or exc}"
                if summary["ok"]:
                    summary.update(exit_reason="log_error", message=why, ok=False)
        if target is not None and log is not None:
            summary["log"] = str(target.finish(summary["ok"]))
            if summary["log"] != str(target.path):
                summary["message"] += f"; log kept at {summary['log']}, {target.path} not replaced"
        self.log = None  # closed and in place: nothing left for release
        return summary

    def release(self) -> None:
        """Release everything the run holds, each step on its own: an error in one (a log that
        cannot be written, a bus that fails on shutdown) never skips the others."""
        log, target, loop = self.log, self.target, self.loop
        if log is not None:  # an exception escaped
            if self.result is None and loop is not None and loop.stats.samples == 0:
                log.abandon()  # refused before the run started: nothing written half-way
                if target is not None:
                    target.discard()
            else:  # still leave a closed, readable log
                try:
                    log.close(summary={"exit_reason": "error"})
                except Exception:
                    log.abandon()
                try:
                    if target is not None:
                        target.finish(False)
                except Exception:
                    pass
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:
                pass
        if self.plant is not None:
            self.plant.stop(grace=1.0)  # idempotent; removes the channel now that we have left it


def _latch_hint(cfg: RunConfig, result) -> str:
    """The run's message; after an ESTOP on a plant this run did not start, with the way out:
    the ESTOP heartbeats latched the shaker and the driver (docs/safety.md)."""
    if cfg.bus is not None and result.mode.name == "ESTOP":
        return f"{result.message}; the shaker and the driver stay latched: rig reset --bus {cfg.bus}"
    return result.message


def summarise(cfg: RunConfig, result, profile, bus_spec: str, rt_info: dict) -> dict:
    """The `--json` object: config, exit reason, per-corner metrics, frame counts sent,
    received and dropped by reason, deadline misses, latency, wall time."""
    from rig.logs.metrics import corner_metrics

    history = result.history
    corners = list(PLANT_CORNERS[cfg.plant])
    bump = "bump" in str(cfg.profile)
    stats = result.stats
    dropped = dict(result.drops)
    dropped["total"] = sum(result.drops.values())
    return {
        "controller": cfg.controller, "profile": cfg.profile, "plant": cfg.plant,
        "clock": cfg.clock, "rate_hz": cfg.rate, "duration_s": profile.duration_s,
        "bus": bus_spec, "log": cfg.log,
        "exit_reason": result.reason, "message": _latch_hint(cfg, result), "final_mode": result.mode.name,
        "ok": result.ok, "signal": result.stop_signal,
        "metrics": corner_metrics(history, cfg.rate, bump=bump, corners=corners),
        "frames": {
            "sent": {**stats.sent, "total": stats.sent_total},
            "received": {**stats.received, "total": stats.received_total},
            "dropped": dropped,
            "incomplete_samples": result.incomplete_samples,
            "skipped_samples": result.skipped_samples,
            "discarded_at_start": stats.discarded_at_start,
            "integrity_faults": dict(stats.integrity),
        },
        "saturated": dict(result.saturated),
        "samples": stats.samples, "run_samples": len(history.get("t", [])),
        "missed_periods": stats.missed_periods, "deadline_misses": stats.deadline_misses,
        "latency": stats.latencies.summary(),
        "bus_latency": stats.bus_latencies.summary(),
        "wall_time_s": round(stats.wall_time, 3),
        "realtime": rt_info,
    }


def _jsonable(o):
    import json

    return json.loads(json.dumps(o, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)))
