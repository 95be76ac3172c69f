"""The real-time loop (the shell around rig.loop.core): it receives, logs, sends and keeps the clock.

The shell owns time: it reads the one monotonic clock (rig.loop.rt.monotonic, shifted once to
the bus's epoch time base so log times and frame time stamps compare) and passes times down
to the codec (stale check, real time only: in lockstep the plant waits for us, so a frame's
wall age says nothing and the sample counter keeps it current), the core and the log. All
policy is the core's (rig.loop.core: samples, safety and modes, the commands, the next
deadline, done); nothing below the shell reads the clock, so a replay of a log through the
same core (rig.loop.replay) reproduces the commands.

Per received frame: log it raw, decode it (E2E check, drops counted by reason), give it to
the core (``on_frame``, or ``on_drop`` for a refused frame); when no frame comes before the
core's deadline, tell it so (``on_deadline``). Each call returns an Output: the shell sends
its frames (one burst: RIG_HEARTBEAT, RIG_DRIVE_CMD, RIG_DAMPER_CMD with SAMPLE_ECHO), logs
the sample, the command and the events, measures the sample-to-command latency (a deadline
miss when it exceeds the period), and waits for the next frame until the output's deadline.
Never send_periodic: a hung loop must go silent.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from rig import CORNERS
from rig.bus import send_burst
from rig.logs.history import RunHistory
from rig.logs.mcaplog import McapLog
from rig.loop import rt
from rig.loop.core import COMMAND_FRAMES, STATUS_FRAMES, Command, LoopCore, Output
from rig.loop.safety import Mode

if TYPE_CHECKING:
    from rig.logs.metrics import RunningMetrics
    from rig.loop.sample import Sample
    from rig.wire.codec import Codec

_RUNNING = (("body_accel", "BODY_ACCEL"), ("deflection", "DEFLECTION"), ("tyre_load", "TYRE_LOAD"),
            ("post_disp", "POST_DISP"))
RIG_SENT = (*COMMAND_FRAMES, "RIG_RESET")
"""Frames only a rig controller sends: from the bus, they are a second sender."""


def rig_name(msg: can.Message, names: dict[int, str]) -> str | None:
    """The rig message a received frame claims to be (None: a 29-bit frame, an error frame
    whose ID is its error class, or an ID the DBC does not have)."""
    return None if msg.is_extended_id or msg.is_error_frame else names.get(msg.arbitration_id)


def second_sender(msg: can.Message, name: str | None) -> bool:
    """A received frame of a message only a rig controller sends (RIG_SENT): another sender."""
    return name in RIG_SENT and msg.is_rx is not False and not msg.is_remote_frame


def integrity_message(name: str, detail: str) -> str:
    """The trip message of a bus-integrity fault on message ``name``."""
    return f"bus integrity fault: {detail} (another node or process sends {name}; docs/safety.md)"


def own_frame_detail(name: str) -> str:
    return f"{name} from the bus: a second rig controller"


@dataclass
class LoopOptions:
    """max_duration [s wall] hard stop; keep_history: the RUN history in the result (else
    ``running_metrics``). Rate, clock and timeouts are the core's (rig.loop.core.CoreConfig)."""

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


class LatencyHistogram:
    """Latencies [s] as counts in fixed bins, so an hour's run holds 1.6 MB, not a sample
    each: 0.1 us bins below 10 ms, 10 us bins from 10 ms to 1 s, one bin above (the maximum
    is kept exact). :meth:`summary`'s p50 and p99 are the lower edge of the bin that holds
    the quantile: within 0.1 us of the value below 10 ms (the summary rounds to 0.1 us)."""

    FINE_S = 1e-7
    FINE_BINS = 100_000  # 0 .. 10 ms
    COARSE_S = 1e-5
    COARSE_BINS = 99_000  # 10 ms .. 1 s

    __slots__ = ("counts", "max_s", "n")

    def __init__(self) -> None:
        self.counts = array("q", bytes(8 * (self.FINE_BINS + self.COARSE_BINS + 1)))
        self.n = 0
        self.max_s = 0.0

    def add(self, latency_s: float) -> None:
        if latency_s < 0.0:
            latency_s = 0.0
        if latency_s < 0.01:
            self.counts[int(latency_s * 1e7)] += 1
        else:
            self.counts[min(self.FINE_BINS + int((latency_s - 0.01) * 1e5), len(self.counts) - 1)] += 1
        self.n += 1
        if latency_s > self.max_s:
            self.max_s = latency_s

    def __len__(self) -> int:
        return self.n

    def _edge_s(self, index: int) -> float:
        if index < self.FINE_BINS:
            return index * self.FINE_S
        return 0.01 + (index - self.FINE_BINS) * self.COARSE_S

    def quantile(self, p: float) -> float:
        """The lower edge [s] of the bin of the ceil(p n)-th smallest latency (n > 0)."""
        import numpy as np

        rank = min(self.n, max(1, math.ceil(p * self.n)))
        index = int(np.searchsorted(np.cumsum(np.frombuffer(self.counts, dtype=np.int64)), rank))
        return min(self._edge_s(index), self.max_s)

    def summary(self) -> dict:
        """p50, p99, max [us] and the count."""
        if not self.n:
            return {"p50_us": None, "p99_us": None, "max_us": None, "n": 0}
        return {"p50_us": round(self.quantile(0.50) * 1e6, 1), "p99_us": round(self.quantile(0.99) * 1e6, 1),
                "max_us": round(self.max_s * 1e6, 1), "n": self.n}


@dataclass
class LoopStats:
    """Counters and the latency histograms of one run: ``latencies`` from the sample's last
    frame read by the loop to RIG_DAMPER_CMD sent [s]; ``bus_latencies`` from the bus time
    stamp of that frame (set by the sender's bus) to RIG_DAMPER_CMD sent [s]."""

    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    received_total: int = 0
    sent_total: int = 0
    samples: int = 0
    missed_periods: int = 0
    deadline_misses: int = 0
    latencies: LatencyHistogram = field(default_factory=LatencyHistogram)
    bus_latencies: LatencyHistogram = field(default_factory=LatencyHistogram)
    wall_time: float = 0.0
    discarded_at_start: int = 0
    send_errors: int = 0
    log_error: str | None = None
    integrity: dict[str, int] = field(default_factory=dict)
    """Bus-integrity faults (second sender) per message."""


@dataclass
class LoopResult:
    """Outcome of a run: exit ``reason`` ('completed' or a trip reason), one-line ``message``,
    final ``mode``, stats, codec drops, and (keep_history) the RUN-time series for metrics
    (rig.logs.history.RunHistory)."""

    reason: str
    message: str
    mode: Mode
    stats: LoopStats
    drops: dict[str, int]
    incomplete_samples: int
    skipped_samples: int
    history: RunHistory
    saturated: dict[str, int] = field(default_factory=dict)
    """Accepted frames per signal that sat at an end of its DBC range (Codec.saturated)."""
    stop_signal: str | None = None
    """The signal (``SIGTERM``...) that stopped the run, when one did."""

    @property
    def ok(self) -> bool:
        return self.reason == "completed"


class RigLoop:
    """Run one closed-loop experiment on ``bus`` with ``core`` (its codec decodes too).

    ``log`` (optional) gets every frame and record; ``plant_alive`` (optional) returns None
    while the plant process we started lives, else a one-line reason it is gone.
    """

    def __init__(self, bus: can.BusABC, core: LoopCore, options: LoopOptions | None = None,
                 log: McapLog | None = None, plant_alive: Callable[[], str | None] | None = None,
                 clock: Callable[[], float] = rt.monotonic) -> None:
        self.bus = bus
        self.core = core
        self.codec: Codec = core.codec  # type: ignore[assignment]  # the core's: one rolling counter per frame
        self.options = options or LoopOptions()
        self.log = log
        self.plant_alive = plant_alive
        self._mono = clock
        self._offset = time.time() - clock()
        self.period = core.period
        self.lockstep = core.lockstep
        self.stats = LoopStats()
        self._stop_signal: str | None = None
        self._stopped_by: str | None = None  # the first signal that stopped the run
        self._log_errors = (OSError, ValueError)
        self._ids = {name: self.codec.frame_id(name) for name in self.codec.names}
        self._names = {fid: name for name, fid in self._ids.items()}
        self._t0_ns = 0  # loop time of the start of run() [ns]
        self._period_ns = round(1e9 * core.period)
        rate = core.config.rate
        self._counts_every = max(1, int(rate // 20))  # /rig/counts at 20 Hz
        self._progress_every = max(1, int(rate))
        self._t = 0.0  # time of the frame being handled (for events raised inside decode)
        self._out: Output | None = None  # the core's last output
        self.codec.on_integrity = self._integrity_fault
        self.history = RunHistory(rate)  # filled while options.keep_history

    def now(self) -> float:
        """Loop time [s] on the bus's time base (epoch), monotonic."""
        return self._mono() + self._offset

    def request_stop(self, why: str) -> None:
        """Ask for an orderly stop (signal handlers call this)."""
        self._stop_signal = why

    @property
    def _tripped(self) -> bool:
        return self._out is not None and self._out.tripped

    # -- the core's outputs ------------------------------------------------------------------
    def _apply(self, out: Output, t: float, latency_from: float | None = None) -> None:
        """Send, count and log what the core said to do (module doc)."""
        self._out = out
        if out.command is None and not out.frames and not out.events:
            return  # most frames: a part of a sample, nothing to do but wait on
        log, stats = self.log, self.stats
        sample, cmd = out.sample, out.command
        sim = sample is not None and log is not None and log.sim_ns is not None
        if sim:  # lockstep: this sample and its command at the sample's simulated time
            log.sim_ns = self._t0_ns + sample.index * self._period_ns  # type: ignore[union-attr, operator]
        if out.flushed:
            self._event(t, "flush")
        if out.frames:
            self._send(out.frames, t)
        if cmd is not None:
            latency = None
            if sample is not None:
                latency = self.now() - t
                stats.samples += 1
                if not out.flushed:
                    stats.latencies.add(latency)
                    if latency > self.period:
                        stats.deadline_misses += 1
                    if latency_from is not None:
                        stats.bus_latencies.add(self.now() - latency_from)
            else:
                stats.missed_periods += 1
            log = self.log
            if log is not None:
                if sample is not None:
                    log.write("sample", t, {"sample": sample.index, "counter": sample.counter,
                                            "missing": list(sample.missing), **sample.values})
                self._log_command(cmd, t, "sample" if sample is not None else "missed", latency)
                if sample is not None and sample.index % self._counts_every == 0:
                    self._log_counts(t, sample.index)
            if sample is not None and cmd.mode == Mode.RUN:
                self._run_sample(sample, cmd)
        for ev in out.events:
            self._event(t, ev.kind, **ev.fields)
        if sim:  # the next sample's frames come one period later in simulated time
            log.sim_ns = self._t0_ns + (sample.index + 1) * self._period_ns  # type: ignore[union-attr, operator]

    def _run_sample(self, sample: Sample, cmd: Command) -> None:
        opts = self.options
        if opts.keep_history:
            self.history.append(cmd.step, sample.values, cmd.currents, cmd.forces, cmd.drive)
        elif opts.running_metrics is not None:
            v = sample.values
            opts.running_metrics.add({f"{q}_{c}": v[f"{Q}_{c}"] for c in opts.running_metrics.corners
                                      for q, Q in _RUNNING})
        if opts.on_progress is not None and cmd.step % self._progress_every == 0:
            opts.on_progress(cmd.step, len(self.core.profile))

    def _send(self, msgs: Sequence[can.Message], t: float) -> None:
        """Send `msgs` as one burst (`rig.bus.send_burst`); a send error is a fault: the core
        trips (the ramp-down is still tried on every later tick; a bus that recovers carries it)."""
        names = [self._names[msg.arbitration_id] for msg in msgs]
        try:
            send_burst(self.bus, msgs)
        except (can.CanError, OSError, ValueError) as exc:
            self.stats.send_errors += 1
            if not self._tripped:
                why = f"bus send error: cannot send {'+'.join(names)}: {' '.join(str(exc).split())}"
                self._event(t, "fail", reason="bus_error", message=why)
                fault = self.core.on_send_error(why, t)
                self._out = fault  # the latest state: deadline, done, mode
                for ev in fault.events:
                    self._event(t, ev.kind, **ev.fields)
            return
        sent = self.stats.sent
        for name in names:
            sent[name] = sent.get(name, 0) + 1
        self.stats.sent_total += len(msgs)
        if self.log is not None:
            for msg in msgs:
                self.log.frame(t, msg.arbitration_id, msg.data, "tx")

    def _fault(self, reason: str, message: str, t: float, source: str, event: bool = True) -> None:
        """A fault found here (not by the core): log it (``fail`` record) and trip."""
        if event:
            self._event(t, "fail", reason=reason, message=message)
        self._apply(self.core.on_fault(reason, message, t, source), t)

    # -- logging -----------------------------------------------------------------------------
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

    def _commit_log(self, t: float) -> None:
        """Write the held log records; on a write error (disk full, file too big, device
        gone) stop logging and trip the run (reason ``log_error``)."""
        log = self.log
        assert log is not None  # called only while logging
        try:
            log.commit()
        except self._log_errors as exc:
            detail = getattr(exc, "strerror", None) or " ".join(str(exc).split()) or type(exc).__name__
            why = f"log write error: cannot write log {getattr(log, 'path', '')}: {detail}"
            self.stats.log_error = why
            self.log = None  # the writer is broken: what was flushed before stays readable
            try:
                log.abandon()
            except Exception:
                pass
            self._fault("log_error", why, t, "log", event=False)  # no records: the log is gone

    def _integrity_fault(self, name: str, detail: str) -> None:
        """A second sender of `name` (module doc): count, log, SAFE."""
        t = self._t
        n = self.stats.integrity.get(name, 0) + 1
        self.stats.integrity[name] = n
        if n == 1:  # the first of each message (a flood of forged frames is counted, not logged each)
            self._event(t, "bus_integrity", message=name, detail=detail)
        if not self.options.integrity_trip:
            return
        self._fault("bus_integrity", integrity_message(name, detail), t, "bus_integrity", event=False)

    def _log_counts(self, t: float, index: int) -> None:
        """/rig/counts (20 Hz): drops by reason, missed periods, deadline misses, incomplete
        samples and samples at a DBC range limit per signal."""
        stats, codec = self.stats, self.codec
        rec = {"sample": index, "dropped_total": sum(codec.drops.values())}
        for reason, n in codec.drops.items():
            rec[f"dropped_{reason}"] = n
        rec["missed_periods"] = stats.missed_periods
        rec["deadline_misses"] = stats.deadline_misses
        rec["incomplete_samples"] = self.core.counts.incomplete_samples
        for name, n in codec.saturated.items():
            rec[f"saturated_{name}"] = n
        if self.log is not None:
            self.log.write("counts", t, rec)

    # -- the loop ----------------------------------------------------------------------------
    def run(self) -> LoopResult:
        """Run until the core says done (profile played, a trip's ramp-down ended). Never
        raises for a trip, a log write error or a bus send error (those trip too)."""
        opts = self.options
        lockstep = self.lockstep
        core, bus, codec, stats = self.core, self.bus, self.codec, self.stats
        names = self._names
        # frames queued before the loop started (a real-time plant streams from before we
        # joined): old, not for this loop; counted, not logged, not decoded
        while bus.recv(0.0) is not None:
            stats.discarded_at_start += 1
        t_start = self.now()
        self._t0_ns = round(t_start * 1e9)
        if self.log is not None and lockstep:
            self.log.sim_ns = self._t0_ns  # log time = simulated time (rig.logs.mcaplog); advanced per sample
        wall_end = None if opts.max_duration is None else t_start + opts.max_duration
        self._event(t_start, "start", clock=core.config.clock, rate_hz=core.config.rate)
        self._apply(core.start(t_start), t_start)
        recv = bus.recv
        decode = codec.decode
        age_check = not lockstep  # see the module doc
        if self.log is not None:
            self.log.defer = True  # no log I/O between a sample's last frame and its command
        with rt.no_gc():
            while True:
                out = self._out
                assert out is not None  # set by start
                if out.done:
                    break
                if self.log is not None and not out.assembling:
                    self._commit_log(self.now())
                if self._stop_signal is not None:
                    why = self._stop_signal
                    self._stop_signal = None
                    self._stopped_by = self._stopped_by or why
                    t = self.now()
                    self._event(t, "stop", why=why)
                    self._apply(core.on_stop(why, t), t)
                    continue
                t = self.now()
                if wall_end is not None and t > wall_end:
                    self._fault("timeout", f"run exceeded its wall-time limit of {opts.max_duration:.0f} s", t, "loop")
                    wall_end = None
                out = self._out  # the fault's, if one came above
                assert out is not None
                timeout = out.deadline - t
                msg = recv(timeout if timeout > 0.0 else 0.0)
                t = self.now()
                if msg is None:
                    gone = self.plant_alive() if self.plant_alive is not None and not self._tripped else None
                    self._apply(core.on_deadline(t, gone), t)
                    continue
                stats.received_total += 1
                if self.log is not None:
                    self.log.frame(t, msg.arbitration_id, msg.data, "rx", timestamp=msg.timestamp,
                                   is_extended_id=msg.is_extended_id)
                name = rig_name(msg, names)
                self._t = t
                if name is not None:
                    stats.received[name] = stats.received.get(name, 0) + 1
                    if second_sender(msg, name):
                        self._integrity_fault(name, own_frame_detail(name))
                        continue
                frame = decode(msg, t if age_check else None)
                if frame is None:
                    self._apply(core.on_drop(name, t), t)
                    continue
                if self.log is not None and frame.name in STATUS_FRAMES:
                    self.log.write("status", t, {"frame": frame.name, **frame.values})
                self._apply(core.on_frame(frame, t), t, latency_from=msg.timestamp)
        stats.wall_time = self.now() - t_start
        reason, message, mode = core.outcome()
        counts = core.counts
        return LoopResult(reason, message, mode, stats, dict(codec.drops), counts.incomplete_samples,
                          counts.skipped_samples, self.history, codec.saturated, self._stopped_by)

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
