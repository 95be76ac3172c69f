"""The real-time loop: bus frames in, commands out, once per DAQ sample.

The loop owns time: it reads the one monotonic clock (rig.loop.rt.monotonic, shifted once to the
bus's epoch time base so log times and frame time stamps compare), and passes times down to
the codec (stale check, real time only: in lockstep the plant waits for us, so a frame's wall
age says nothing and the sample counter keeps it current), the core and the log. Nothing below it reads the clock, so a replay
of a log through the same core (rig.loop.replay) reproduces the commands.

Per received frame: log it raw, decode it (E2E check, drops counted by reason), give it to
the core. When the core completes a DAQ sample (body acceleration frame, last of 5), compute
and send RIG_HEARTBEAT, RIG_DRIVE_CMD, RIG_DAMPER_CMD (last; SAMPLE_ECHO = sample counter),
then log. Compute is triggered by the sample; the sample-to-command latency is measured
and a deadline miss counted when it exceeds the period. When no sample comes for a period
(``tick`` below), the loop sends heartbeat and held commands itself, and the core counts a
missed sample (sensor timeout -> SAFE). Never send_periodic: a hung loop must go silent.

I/O faults are faults: a log write error (a disk filling) or a bus send error trips the run
(SAFE: fail-safe current, drive ramped down, reason ``log_error`` / ``bus_error``) instead of
escaping as an exception; the loop stops logging after a write error (what was flushed
before stays readable) and keeps trying to send the ramp-down after a send error.

Bus integrity (docs/safety.md): a frame with an ID this loop sends (RIG_*) that comes from
the bus is another sender of a contract frame; so is a message whose counters interleave
(rig.wire.codec: repeated resyncs within a window). Either is counted per message
(``LoopStats.integrity``), logged as a /rig/event ``bus_integrity`` record and trips SAFE.
Every trip, whatever its source (sample, status frame, missed period, the loop itself), is a
/rig/event ``trip`` record.
"""
from __future__ import annotations

import math
import signal
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from rig import CORNERS
from rig.bus import send_burst
from rig.logs.mcaplog import McapLog
from rig.loop import rt
from rig.loop.core import Command, LoopCore
from rig.loop.safety import Mode
from rig.wire.codec import Codec

if TYPE_CHECKING:
    from rig.logs.metrics import RunningMetrics
    from rig.loop.sample import Sample

_RUNNING = (("body_accel", "BODY_ACCEL"), ("deflection", "DEFLECTION"), ("tyre_load", "TYRE_LOAD"),
            ("post_disp", "POST_DISP"))
DRIVE_SIGNALS = tuple(f"POST_SETPOINT_{c}" for c in CORNERS)
CURRENT_SIGNALS = tuple(f"COIL_CURRENT_{c}" for c in CORNERS)
COMMAND_FRAMES = ("RIG_HEARTBEAT", "RIG_DRIVE_CMD", "RIG_DAMPER_CMD")  # one tick's, in send order
STATUS_FRAMES = ("DRV_STATUS", "SHAKER_STATUS", "DRV_LATCH")
RIG_SENT = (*COMMAND_FRAMES, "RIG_RESET")
"""Frames only a rig controller sends: from the bus, they are a second sender."""


@dataclass
class LoopOptions:
    """rate [Hz]; clock 'realtime' or 'lockstep'; start_timeout [s wall] for the first sample;
    lockstep_timeout [s wall] without a sample before a missed period counts in lockstep
    (the plant may be slow, not gone); max_duration [s wall] hard stop."""

    rate: float = 500.0
    clock: str = "lockstep"
    start_timeout: float = 5.0
    lockstep_timeout: float = 0.25
    max_duration: float | None = None
    keep_history: bool = True
    running_metrics: RunningMetrics | None = None
    """A rig.logs.metrics.RunningMetrics fed with every RUN sample when keep_history is off."""
    on_progress: Callable[[int, int], None] | None = None
    """Called with (profile step, profile length) once per second of profile."""
    integrity_trip: bool = True
    """A bus-integrity fault trips SAFE (the default, always in `rig run`). False only
    counts and logs it: for scripts/fuzz_frames.py, which floods the bus with forged frames
    on purpose and counts what the loop does with each."""


@dataclass
class LoopStats:
    """Counters and the latency record of one run: ``latencies`` from the sample's last
    frame read by the loop to RIG_DAMPER_CMD sent [s]; ``bus_latencies`` from the bus time
    stamp of that frame (set by the sender's bus) to RIG_DAMPER_CMD sent [s]."""

    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    received_total: int = 0
    sent_total: int = 0
    samples: int = 0
    missed_periods: int = 0
    deadline_misses: int = 0
    latencies: array = field(default_factory=lambda: array("d"))
    bus_latencies: array = field(default_factory=lambda: array("d"))
    wall_time: float = 0.0
    discarded_at_start: int = 0
    send_errors: int = 0
    log_error: str | None = None
    integrity: dict[str, int] = field(default_factory=dict)
    """Bus-integrity faults (second sender) per message."""


@dataclass
class LoopResult:
    """Outcome of a run: exit ``reason`` ('completed' or a trip reason), one-line ``message``,
    final ``mode``, stats, codec drops, and (keep_history) the RUN-time series for metrics:
    ``history[name]`` lists per RUN sample, names ``t``, ``post_disp_FL``, ``body_accel_FL``..."""

    reason: str
    message: str
    mode: Mode
    stats: LoopStats
    drops: dict[str, int]
    incomplete_samples: int
    skipped_samples: int
    history: dict[str, list[float]]
    rt: dict
    saturated: dict[str, int] = field(default_factory=dict)
    """Accepted frames per signal that sat at an end of its DBC range (Codec.saturated)."""

    @property
    def ok(self) -> bool:
        return self.reason == "completed"


class RigLoop:
    """Run one closed-loop experiment on ``bus`` with ``core``.

    ``log`` (optional) gets every frame and record; ``plant_alive`` (optional) returns None
    while the plant process we started lives, else a one-line reason it is gone.
    """

    def __init__(self, bus: can.BusABC, core: LoopCore, codec: Codec | None = None,
                 options: LoopOptions | None = None, log: McapLog | None = None,
                 plant_alive: Callable[[], str | None] | None = None,
                 clock: Callable[[], float] = rt.monotonic) -> None:
        self.bus = bus
        self.core = core
        self.codec = codec or Codec()
        self.options = options or LoopOptions()
        self.log = log
        self.plant_alive = plant_alive
        self._mono = clock
        self._offset = time.time() - clock()
        self.period = 1.0 / self.options.rate
        self.stats = LoopStats()
        self._stop_signal: str | None = None
        self._log_errors = (OSError, ValueError)
        self._ids = {name: self.codec.frame_id(name) for name in self.codec.names}
        self._enc_heartbeat = self.codec.encoder("RIG_HEARTBEAT", ("MODE",))
        self._enc_drive = self.codec.encoder("RIG_DRIVE_CMD", DRIVE_SIGNALS)
        self._enc_damper = self.codec.encoder("RIG_DAMPER_CMD", (*CURRENT_SIGNALS, "SAMPLE_ECHO"))
        self._names = {fid: name for name, fid in self._ids.items()}
        self._t0_ns = 0  # loop time of the start of run() [ns]
        self._period_ns = round(1e9 / self.options.rate)
        self._counts_every = max(1, int(self.options.rate // 20))  # /rig/counts at 20 Hz
        self._own_ids = frozenset(self._ids[n] for n in RIG_SENT if n in self._ids)
        self._trips_logged = 0
        self._t = 0.0  # time of the frame being handled (for events raised inside decode)
        self.codec.on_integrity = self._integrity_fault
        self.history: dict[str, list[float]] = {}
        if self.options.keep_history:
            for key in ("t", "step"):
                self.history[key] = []
            for c in CORNERS:
                for q in ("post_disp", "body_accel", "deflection", "tyre_load", "wheel_accel",
                          "current", "force", "drive"):
                    self.history[f"{q}_{c}"] = []

    def now(self) -> float:
        """Loop time [s] on the bus's time base (epoch), monotonic."""
        return self._mono() + self._offset

    def request_stop(self, why: str) -> None:
        """Ask for an orderly stop (signal handlers call this)."""
        self._stop_signal = why

    # -- sending -----------------------------------------------------------------------------
    def _send(self, name: str, values: dict, t: float) -> None:
        self._send_frames((name,), [self.codec.encode(name, values)], t)

    def _send_frames(self, names: tuple[str, ...], msgs: list, t: float) -> None:
        """Send `msgs` (named `names`) as one burst (`rig.bus.send_burst`)."""
        try:
            send_burst(self.bus, msgs)
        except (can.CanError, OSError, ValueError) as exc:
            # a fault, not an exception out of the loop: trip (the ramp-down is still tried
            # on every later tick; a bus that recovers carries it)
            self.stats.send_errors += 1
            if not self.core.safety.tripped:
                why = f"bus send error: cannot send {'+'.join(names)}: {' '.join(str(exc).split())}"
                self._event(t, "fail", reason="bus_error", message=why)
                self.core.fail("bus_error", why)
                self._log_trips(t, "bus")
            return
        sent = self.stats.sent
        for name in names:
            sent[name] = sent.get(name, 0) + 1
        self.stats.sent_total += len(msgs)
        if self.log is not None:
            for msg in msgs:
                self.log.frame(t, msg.arbitration_id, msg.data, "tx")

    def _send_command(self, cmd: Command, t: float) -> None:
        """Heartbeat, drive and damper command of one tick, in that order (the positional
        encoders give the frames `codec.encode` gives for the same values)."""
        msgs = [self._enc_heartbeat((int(cmd.mode),)), self._enc_drive(cmd.drive),
                self._enc_damper((*cmd.currents, cmd.echo))]
        self._send_frames(COMMAND_FRAMES, msgs, t)

    def _log_command(self, cmd: Command, t: float, kind: str, latency: float | None) -> None:
        log = self.log
        assert log is not None  # called only while logging
        rec = {"kind": kind, "mode": cmd.mode.name, "sample": cmd.sample, "echo": cmd.echo,
               "step": cmd.step}
        for c, v in zip(CORNERS, cmd.currents):
            rec[f"current_{c}"] = v
        for c, v in zip(CORNERS, cmd.drive):
            rec[f"drive_{c}"] = v
        if latency is not None:
            rec["latency_s"] = latency
        log.write("command", t, rec)
        if cmd.forces:
            log.write("force", t, {"sample": cmd.sample, **dict(zip(CORNERS, cmd.forces))})
        if cmd.estimates:
            est: dict[str, float] = {"sample": cmd.sample}
            for c, x in zip(CORNERS, cmd.estimates):
                if len(x) == 4:
                    est[f"body_disp_{c}"], est[f"deflection_{c}"] = x[0], x[1]
                    est[f"body_vel_{c}"], est[f"deflection_rate_{c}"] = x[2], x[3]
            log.write("estimate", t, est)

    def _event(self, t: float, kind: str, **fields) -> None:
        if self.log is not None:
            self.log.write("event", t, {"kind": kind, **fields})

    def _commit_log(self, t: float) -> bool:
        """Write the held log records; on a write error (disk full, file too big, device
        gone) stop logging and trip the run (reason ``log_error``). False after an error."""
        log = self.log
        assert log is not None  # called only while logging
        try:
            log.commit()
            return True
        except self._log_errors as exc:
            detail = getattr(exc, "strerror", None) or " ".join(str(exc).split()) or type(exc).__name__
            why = f"log write error: cannot write log {getattr(log, 'path', '')}: {detail}"
            self.stats.log_error = why
            self.log = None  # the writer is broken: what was flushed before stays readable
            try:
                log.abandon()
            except Exception:
                pass
            if not self.core.safety.tripped:
                self.core.fail("log_error", why)  # no trip record: the log is gone
                self._trips_logged = len(self.core.safety.trips)
            return False

    def _log_trips(self, t: float, source: str) -> None:
        """A /rig/event ``trip`` record for every trip not logged yet."""
        trips = self.core.safety.trips
        while self._trips_logged < len(trips):
            trip = trips[self._trips_logged]
            self._trips_logged += 1
            self._event(t, "trip", reason=trip.reason, message=trip.message, mode=trip.mode.name, source=source)

    def _integrity_fault(self, name: str, detail: str) -> None:
        """A second sender of `name` (module doc): count, log, SAFE."""
        t = self._t
        n = self.stats.integrity.get(name, 0) + 1
        self.stats.integrity[name] = n
        if n == 1:  # the first of each message (a flood of forged frames is counted, not logged each)
            self._event(t, "bus_integrity", message=name, detail=detail)
        if not self.options.integrity_trip:
            return
        self.core.fail("bus_integrity", f"bus integrity fault: {detail} (another node or process sends "
                       f"{name}; docs/safety.md)")
        self._log_trips(t, "bus_integrity")

    # -- the loop ----------------------------------------------------------------------------
    def run(self) -> LoopResult:
        """Run until the profile has played or a trip's ramp-down ended. Never raises for a
        trip, a log write error or a bus send error (those trip too)."""
        opts = self.options
        lockstep = opts.clock == "lockstep"
        core, bus, codec, stats, log = self.core, self.bus, self.codec, self.stats, self.log
        period = self.period
        names = self._names
        # frames queued before the loop started (a real-time plant streams from before we
        # joined): old, not for this loop; counted, not logged, not decoded
        while bus.recv(0.0) is not None:
            stats.discarded_at_start += 1
        t_start = self.now()
        self._t0_ns = round(t_start * 1e9)
        if log is not None and lockstep:
            log.sim_ns = self._t0_ns  # log time = simulated time (rig.logs.mcaplog); advanced per sample
        wall_end = None if opts.max_duration is None else t_start + opts.max_duration
        next_tick = t_start  # first heartbeat at once (lockstep plants wait for one)
        first_sample = False
        self._event(t_start, "start", clock=opts.clock, rate_hz=opts.rate)
        recv = bus.recv
        decode = codec.decode
        age_check = not lockstep  # see the module doc
        progress_every = max(1, int(opts.rate))
        n_profile = len(core.profile)
        # longest wait for the rest of a sample once one of its frames came (frames of a
        # sample are sent back to back; in lockstep a loaded machine may stall the plant, so
        # wait as long as for a sample; a body frame that came but was dropped ends it at once)
        partial_wait = opts.lockstep_timeout if lockstep else 0.5 * period
        body_id = self._ids["DAQ_ACCEL_BODY"]
        own_ids = self._own_ids
        self._progress = (progress_every, n_profile)
        if log is not None:
            log.defer = True  # no log I/O between a sample's last frame and its command
        with rt.no_gc():
            while not core.finished:
                if log is not None and not core.assembler.pending:
                    if not self._commit_log(self.now()):
                        log = None
                if self._stop_signal is not None:
                    why = self._stop_signal
                    self._stop_signal = None
                    t = self.now()
                    self._event(t, "stop", why=why)
                    core.stop("interrupted", f"interrupted by {why}: drive ramped down")
                    self._log_trips(t, "signal")
                    if core.finished:
                        break
                t = self.now()
                if wall_end is not None and t > wall_end:
                    self._event(t, "fail", reason="timeout")
                    core.fail("timeout", f"run exceeded its wall-time limit of {opts.max_duration:.0f} s")
                    self._log_trips(t, "loop")
                    wall_end = None
                timeout = next_tick - t
                msg = recv(timeout if timeout > 0.0 else 0.0)
                t = self.now()
                if msg is None:
                    next_tick = self._on_tick(t, first_sample, t_start, lockstep)
                    continue
                stats.received_total += 1
                if log is not None:
                    log.frame(t, msg.arbitration_id, msg.data, "rx", timestamp=msg.timestamp,
                              is_extended_id=msg.is_extended_id)
                aid = msg.arbitration_id
                # a 29-bit frame or an error frame (its ID is the error class) is no rig frame
                name = None if msg.is_extended_id or msg.is_error_frame else names.get(aid)
                if name is not None:
                    stats.received[name] = stats.received.get(name, 0) + 1
                    if aid in own_ids and msg.is_rx is not False and not (
                            msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
                        self._t = t
                        self._integrity_fault(name, f"{name} from the bus: a second rig controller")
                        continue
                self._t = t
                frame = decode(msg, t if age_check else None)
                if frame is None:
                    if msg.arbitration_id == body_id and core.assembler.pending:
                        # the sample's last frame came but was dropped: complete it now
                        self._event(t, "flush")
                        closed = core.flush_sample(t)
                        assert closed is not None  # a sample was pending
                        self._handle_sample(closed, t, progress_every, n_profile, flushed=True)
                        next_tick = t + (opts.lockstep_timeout if lockstep and not core.safety.tripped
                                         else 1.5 * period)
                    continue
                if frame.name in STATUS_FRAMES:
                    if log is not None:
                        log.write("status", t, {"frame": frame.name, **frame.values})
                    sample = core.on_frame(frame, t)
                    if len(core.safety.trips) != self._trips_logged:
                        self._log_trips(t, frame.name)
                else:
                    sample = core.on_frame(frame, t)
                if sample is None:
                    if core.assembler.pending and next_tick > t + partial_wait:
                        next_tick = t + partial_wait
                    continue
                first_sample = True
                self._handle_sample(sample, t, progress_every, n_profile)
                stats.bus_latencies.append(self.now() - msg.timestamp)
                if core.assembler.pending:
                    next_tick = t + partial_wait  # rest of this sample: wait only so long
                elif lockstep and not core.safety.tripped:
                    next_tick = t + opts.lockstep_timeout
                else:
                    next_tick = t + 1.5 * period
        t_end = self.now()
        stats.wall_time = t_end - t_start
        trip = core.safety.trip
        if trip is None:
            reason, message = "completed", "profile played"
        else:
            reason, message = trip.reason, trip.message
        return LoopResult(reason, message, core.safety.mode, stats, dict(codec.drops),
                          core.assembler.incomplete, core.assembler.skipped, self.history, {},
                          codec.saturated)

    def _handle_sample(self, sample: Sample, t: float, progress_every: int, n_profile: int,
                       flushed: bool = False) -> None:
        """Compute and send the command answering ``sample``; stats, log, history."""
        core, stats, log, opts = self.core, self.stats, self.log, self.options
        sim = log is not None and log.sim_ns is not None
        if sim:  # lockstep: this sample and its command at the sample's simulated time
            log.sim_ns = self._t0_ns + sample.index * self._period_ns  # type: ignore[union-attr]
        before = core.safety.mode
        cmd = core.on_sample(sample)
        self._send_command(cmd, t)
        latency = self.now() - t
        stats.samples += 1
        if not flushed:
            stats.latencies.append(latency)
            if latency > self.period:
                stats.deadline_misses += 1
        if log is not None:
            log.write("sample", t, {"sample": sample.index, "counter": sample.counter,
                                    "missing": list(sample.missing), **sample.values})
            self._log_command(cmd, t, "sample", latency)
            if sample.index % self._counts_every == 0:
                self._log_counts(t, sample.index)
        if cmd.mode == Mode.RUN:
            if opts.keep_history:
                self._record(sample, cmd)
            elif opts.running_metrics is not None:
                v = sample.values
                opts.running_metrics.add({f"{q}_{c}": v[f"{Q}_{c}"] for c in opts.running_metrics.corners
                                          for q, Q in _RUNNING})
            if opts.on_progress is not None and cmd.step % progress_every == 0:
                opts.on_progress(cmd.step, n_profile)
        if cmd.mode != before:
            self._mode_change(t, before, cmd.mode)
        if sim:  # the next sample's frames come one period later in simulated time
            log.sim_ns = self._t0_ns + (sample.index + 1) * self._period_ns  # type: ignore[union-attr]
        if len(core.safety.trips) != self._trips_logged:
            self._log_trips(t, "sample")


    def _log_counts(self, t: float, index: int) -> None:
        """/rig/counts (20 Hz): drops by reason, missed periods, deadline misses, incomplete
        samples and, where the core counts them, samples at a DBC range limit per signal."""
        stats, codec, core = self.stats, self.codec, self.core
        rec = {"sample": index, "dropped_total": sum(codec.drops.values())}
        for reason, n in codec.drops.items():
            rec[f"dropped_{reason}"] = n
        rec["missed_periods"] = stats.missed_periods
        rec["deadline_misses"] = stats.deadline_misses
        rec["incomplete_samples"] = core.assembler.incomplete
        saturated = getattr(core, "saturated", None) or getattr(codec, "saturated", None)
        if isinstance(saturated, dict):
            for name, n in saturated.items():
                rec[f"saturated_{name}"] = n
        if self.log is not None:
            self.log.write("counts", t, rec)

    def drain(self, quiet: float = 0.05, limit: float = 1.0, until: float | None = None) -> int:
        """After the run: log (raw, rx) the frames still arriving, so the log holds every
        frame the plant sent; the core sees none of them (an event marks where draining
        starts; replay stops there). Bounded, never "until the bus goes quiet" alone (a
        free-running plant, a DAQ or a bench never does): it ends when ``quiet`` s pass
        without a frame, after ``limit`` s in all, or (``until``, bus time) at the first frame
        stamped after ``until`` (joined to a plant that streams on: only what was sent
        before the run ended). Returns the frames drained."""
        t = self.now()
        self._event(t, "drain")
        end = self._mono() + limit
        n = 0
        while True:
            left = end - self._mono()
            if left <= 0.0:
                return n
            msg = self.bus.recv(min(quiet, left))
            if msg is None:
                return n
            if until is not None and msg.timestamp > until:
                return n
            n += 1
            self.stats.received_total += 1
            name = self._names.get(msg.arbitration_id)
            if name is not None:
                self.stats.received[name] = self.stats.received.get(name, 0) + 1
            if self.log is not None:
                self.log.frame(self.now(), msg.arbitration_id, msg.data, "rx", timestamp=msg.timestamp,
                               is_extended_id=msg.is_extended_id)

    def _on_tick(self, t: float, first_sample: bool, t_start: float, lockstep: bool) -> float:
        """No frame before the tick deadline: close a partial sample, or count a missed
        period and send heartbeat + held commands. Returns the next tick time."""
        core, period = self.core, self.period
        if core.assembler.pending:
            self._event(t, "flush")
            sample = core.flush_sample(t)
            assert sample is not None  # a sample was pending
            self._handle_sample(sample, t, *self._progress, flushed=True)
            if lockstep and not core.safety.tripped:
                return t + self.options.lockstep_timeout
            return t + 1.5 * period
        if self.plant_alive is not None and not core.safety.tripped:
            gone = self.plant_alive()
            if gone:
                self._event(t, "fail", reason="lost_plant", message=gone)
                core.fail("lost_plant", gone)
                self._log_trips(t, "loop")
        if not first_sample:
            if t - t_start > self.options.start_timeout and not core.safety.tripped:
                self._event(t, "fail", reason="no_plant")
                core.fail("no_plant", f"no DAQ sample from the plant within "
                          f"{self.options.start_timeout:.0f} s: is a plant on the bus?")
                self._log_trips(t, "loop")
                core.done = True
                return t
            if core.safety.tripped:
                core.done = True
                return t
            self._event(t, "idle_tick")
            self._send("RIG_HEARTBEAT", {"MODE": int(core.safety.mode)}, t)
            return t + period
        before = core.safety.mode
        cmd = core.on_missed()
        self.stats.missed_periods += 1
        self._send_command(cmd, t)
        if self.log is not None:
            self._log_command(cmd, t, "missed", None)
        if cmd.mode != before:
            self._mode_change(t, before, cmd.mode)
        if len(core.safety.trips) != self._trips_logged:
            self._log_trips(t, "missed")
        if lockstep and not core.safety.tripped:
            return t + self.options.lockstep_timeout
        return t + period

    def _mode_change(self, t: float, old: Mode, new: Mode) -> None:
        trip = self.core.safety.trip
        fields = {"from": old.name, "to": new.name}
        if trip is not None and new in (Mode.SAFE, Mode.ESTOP):
            fields.update(reason=trip.reason, message=trip.message)
        self._event(t, "mode", **fields)

    def _record(self, sample, cmd: Command) -> None:
        h = self.history
        h["t"].append(cmd.step * self.period)
        h["step"].append(cmd.step)
        v = sample.values
        for i, c in enumerate(CORNERS):
            h[f"post_disp_{c}"].append(v[f"POST_DISP_{c}"])
            h[f"body_accel_{c}"].append(v[f"BODY_ACCEL_{c}"])
            h[f"deflection_{c}"].append(v[f"DEFLECTION_{c}"])
            h[f"tyre_load_{c}"].append(v[f"TYRE_LOAD_{c}"])
            h[f"wheel_accel_{c}"].append(v[f"WHEEL_ACCEL_{c}"])
            h[f"current_{c}"].append(cmd.currents[i])
            h[f"force_{c}"].append(cmd.forces[i] if cmd.forces else 0.0)
            h[f"drive_{c}"].append(cmd.drive[i])


class SignalStop:
    """Context manager: SIGINT/SIGTERM end a run in an orderly way in every phase.

    While a loop is attached (``SignalStop(loop)`` or ``attach``) a signal asks it for an
    orderly stop (SAFE, drive ramped down, log closed). Before one is attached (starting the
    plant, opening the bus) a signal raises KeyboardInterrupt, so the caller's ``finally``
    releases what it started. After ``detach`` (the bounded end of a run: drain, summary,
    closing the log) a signal is only recorded in ``late``: that phase ends on its own within
    about a second, and an exception there would cost the log its footer.
    """

    def __init__(self, loop: RigLoop | None = None):
        self.loop = loop
        self.late: str | None = None
        self._quiet = False
        self._old: dict[int, Any] = {}  # signal -> the handler signal.signal returned

    def attach(self, loop: RigLoop) -> None:
        self.loop = loop

    def detach(self) -> None:
        self.loop = None
        self._quiet = True

    def __enter__(self) -> SignalStop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not in the main thread
                pass
        return self

    def _handler(self, signum, _frame) -> None:
        name = signal.Signals(signum).name
        if self.loop is not None:
            self.loop.request_stop(name)
        elif self._quiet:
            self.late = name
        else:
            raise KeyboardInterrupt(name)

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def latency_stats(latencies: list[float]) -> dict:
    """p50, p99, max of the sample-to-command latencies [us]."""
    if not len(latencies):
        return {"p50_us": None, "p99_us": None, "max_us": None, "n": 0}
    import numpy as np

    xs = np.sort(np.asarray(latencies, dtype=float))  # an array("d") of a long run: 8 bytes a sample
    n = len(xs)

    def q(p: float) -> float:
        return float(xs[min(n - 1, max(0, math.ceil(p * n) - 1))]) * 1e6

    return {"p50_us": round(q(0.50), 1), "p99_us": round(q(0.99), 1), "max_us": round(float(xs[-1]) * 1e6, 1), "n": n}
