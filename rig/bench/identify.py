"""Bench identification of the MR damper over the bus (section 4.4.2.1, Table 4.4; eq. 4.32).

A BenchSession plays a rig.bench.schedule schedule against the single-damper bench
(`rig plant --model bench` or a real tester on SocketCAN): per BENCH_FORCE sample it
records force, rod displacement and velocity, and answers with RIG_HEARTBEAT,
RIG_DRIVE_CMD (POST_SETPOINT_FL = rod setpoint) and RIG_DAMPER_CMD (COIL_CURRENT_FL,
SAMPLE_ECHO). Every frame goes to the raw MCAP log. The analysis is controllers.identification.

Time base: sample index / rate. The plant (lockstep or real time) applies the command that
answers sample k from sample k on, so a step commanded in answer to sample k starts at
t = k / rate; on a real bench this includes the bus and driver latency, as it should.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers.identification import (
    LAG_DEFINITION,
    LAG_FIGURES,
    BinghamFit,
    NoResponseError,
    StepLag,
    analyse_step,
    bingham_shape,
    coulomb_curve,
    force_response,
    lag_model_from_steps,
    settled_forces,
    summarise_lags,
    within_window_slope,
)
from rig.bench.schedule import BenchSchedule
from rig.errors import RigError
from rig.inputs import load_lag_result  # noqa: F401 (its home is light, for rig run's checks)
from rig.logs.mcaplog import McapLog
from rig.wire.codec import Codec
from rig.wire.protection import COUNTER_MODULO, counter_delta, counter_of

# Table 4.4 of the chapter: response lag [ms] per transition.
CHAPTER_TABLE_4_4_MS = {
    "0-0.5A": 20.7, "0-1.0A": 22.4, "0-1.5A": 20.3, "0-2.0A": 21.6,
    "0.5-0A": 26.4, "1.0-0A": 25.6, "1.5-0A": 27.7, "2.0-0A": 26.3,
}


LATE_MARGIN_S = 0.0003
"""The plant steps sample k this long before the next tick (rig.plant.node.STEP_MARGIN_S's
contract value): an answer later than one period minus this has missed its sample."""
REARM_TIMEOUT_S = 3.0
DEAD_TIME_OUTLIER_S = 0.001
"""A step whose dead time is this far from the median of its transition (3 steps or more) is
damaged: a command that acted one sample (2 ms) late shifts it by a whole sample."""
RESIDUAL_OUTLIER = 4.0
"""A step whose fit residual [N] is this many times the median of the test's steps is damaged."""


def _choices(codec: Codec, message: str, signal: str) -> dict[int, str]:
    """Value names of an enum signal, from the DBC's VAL_ table."""
    sig = codec.message(message).get_signal_by_name(signal)
    return {int(k): str(v) for k, v in (sig.choices or {}).items()}


class BenchStopped(RigError):  # noqa: N818  (a stop the operator asked for, not an error)
    """SIGINT/SIGTERM during a bench test: the session left the bench safe and stopped."""

    def __init__(self, signame: str):
        super().__init__(f"stopped by {signame}")
        self.signame = signame


@dataclass
class BenchRecord:
    """Per-sample arrays of one schedule played on the bench (NaN where a sample was lost),
    with what the bench reported about its timing and state while it ran."""

    rate: float
    force: np.ndarray          # [N]
    rod_disp: np.ndarray       # [m]
    rod_vel: np.ndarray        # [m/s]
    current_cmd: np.ndarray    # [A], commanded in answer to each sample
    lost: int = 0
    answer_latency: np.ndarray | None = None  # [s] bus timestamp of sample k -> our answer sent
    timing: list = field(default_factory=list)  # (k, DAQ_TIMING values) as received with sample k
    shaker: list = field(default_factory=list)  # (k, STATE, CAUSE) at every change
    failsafe_at: list = field(default_factory=list)  # k of every DRV_STATUS with FAILSAFE = 1
    stopped_following: int | None = None  # first k where the shaker left RUNNING, if it did
    rearm_s: float = 0.0       # time spent re-arming the bench before the schedule [s]

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.force.size) / self.rate

    def late_samples(self) -> tuple[set[int], list[tuple[int, int]], int, int]:
        """What the plant's DAQ_TIMING frames say about this record: (sample indices known to
        be late, spans [a, b] of several late samples it could not name one by one, late
        samples in all, clock overruns in all). A frame received with sample k counts the
        late samples since the previous frame, all within [k - FIRST_LATE_AGE, k -
        LAST_LATE_AGE] (DBC comment); counts are differences modulo the field."""
        known: set[int] = set()
        spans: list[tuple[int, int]] = []
        total = overruns = 0
        prev = None
        for k, values in self.timing:
            if prev is not None:
                d = (int(values["LATE_SAMPLES"]) - int(prev["LATE_SAMPLES"])) % 4096
                overruns += (int(values["OVERRUNS"]) - int(prev["OVERRUNS"])) % 256
                total += d
                if d:
                    first, last = k - int(values["FIRST_LATE_AGE"]), k - int(values["LAST_LATE_AGE"])
                    known.update((first, last))
                    if d > 2 or (d == 2 and last - first > 1):
                        spans.append((first, last))
            prev = values
        return known, spans, total, overruns


class BenchSession:
    """Talk to the bench over ``bus`` (a python-can bus) at ``rate`` [Hz].

    Every `play` first re-arms the bench: IDLE heartbeats and 0 A damper commands answering
    each sample (no drive) until SHAKER_STATUS says READY and DRV_STATUS is not fail-safe, so
    a test right after another one (the shaker latched in HOLD when the last one stopped
    driving it) starts from a bench that follows the drive. A latched INTERLOCK or e-stop is
    not cleared here (an operator's reset is); it is an error naming its cause.
    """

    def __init__(self, bus, rate: float = 500.0, codec: Codec | None = None,
                 log: McapLog | None = None, start_timeout: float = 5.0,
                 sample_timeout: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 rearm_timeout: float = REARM_TIMEOUT_S):
        self.bus = bus
        self.rate = rate
        self.codec = codec or Codec()
        self.log = log
        self.start_timeout = start_timeout
        self.sample_timeout = sample_timeout
        self.rearm_timeout = rearm_timeout
        self._clock = clock
        self._t0 = clock()
        self._bench_id = self.codec.frame_id("BENCH_FORCE")
        self._shaker_id = self.codec.frame_id("SHAKER_STATUS")
        self._drv_id = self.codec.frame_id("DRV_STATUS")
        self._timing_id = self.codec.frame_id("DAQ_TIMING") if "DAQ_TIMING" in self.codec.names else None
        self._state_names = _choices(self.codec, "SHAKER_STATUS", "STATE")
        self._cause_names = _choices(self.codec, "SHAKER_STATUS", "CAUSE")
        by_name = {v: k for k, v in self._state_names.items()}
        self._ready, self._interlock = by_name["READY"], by_name["INTERLOCK"]
        self._running_state = by_name["RUNNING"]
        self.stop_signal: str | None = None  # set by a signal handler: stop at the next frame
        self.playing = False
        self.shaker_state: tuple[int, int] | None = None  # (STATE, CAUSE) last seen
        self.driver_failsafe: int | None = None
        self._timing: list = []
        self._shaker_log: list = []
        self._failsafe_at: list = []
        self._k = 0
        self.last_sample_t: float | None = None  # session time of the last sample answered
        self.samples_answered = 0
        self.frames_sent = 0
        self.frames_received = 0

    def _now(self) -> float:
        return self._clock() - self._t0

    def now(self) -> float:
        """Session time [s] (the log's time base)."""
        return self._now()

    def _send(self, name: str, values: dict, counter: int | None = None) -> None:
        msg = self.codec.encode(name, values, counter)
        self.bus.send(msg)
        self.frames_sent += 1
        if self.log is not None:
            self.log.frame(self._now(), msg.arbitration_id, msg.data, "tx", timestamp=msg.timestamp or None)

    def _tick(self, mode: str, rod: float | None, current: float, echo: int) -> None:
        self._send("RIG_HEARTBEAT", {"MODE": mode})
        if rod is not None:
            self._send("RIG_DRIVE_CMD", {"POST_SETPOINT_FL": rod})
        self._send("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": current, "SAMPLE_ECHO": counter_of(echo)})

    def _check_stop(self) -> None:
        if self.stop_signal is not None:
            raise BenchStopped(self.stop_signal)

    def _next_sample(self, deadline: float, idle_heartbeat: bool):
        """Next valid BENCH_FORCE frame before ``deadline`` (session time), or None. Status
        and timing frames on the way are noted."""
        last_hb = -1.0
        while True:
            self._check_stop()
            now = self._now()
            if now >= deadline:
                return None
            if idle_heartbeat and now - last_hb >= 0.02:
                self._send("RIG_HEARTBEAT", {"MODE": "IDLE"})
                last_hb = now
            msg = self.bus.recv(timeout=min(0.02, deadline - now))
            if msg is None:
                continue
            self.frames_received += 1
            if self.log is not None:
                self.log.frame(self._now(), msg.arbitration_id, msg.data, "rx", timestamp=msg.timestamp)
            aid = msg.arbitration_id
            if aid == self._bench_id:
                frame = self.codec.decode(msg, msg.timestamp)
                if frame is not None:
                    return frame
            elif aid == self._shaker_id or aid == self._drv_id or aid == self._timing_id:
                frame = self.codec.decode(msg, msg.timestamp)
                if frame is None:
                    continue
                if aid == self._shaker_id:
                    state = (int(frame.values["STATE"]), int(frame.values["CAUSE"]))
                    if state != self.shaker_state:
                        self._shaker_log.append((self._k, *state))
                    self.shaker_state = state
                elif aid == self._drv_id:
                    self.driver_failsafe = int(frame.values["FAILSAFE"])
                    if self.driver_failsafe:
                        self._failsafe_at.append(self._k)
                else:
                    self._timing.append((self._k, frame.values))

    def _shaker_text(self) -> str:
        if self.shaker_state is None:
            return "no SHAKER_STATUS seen"
        state, cause = self.shaker_state
        return f"shaker {self.state_name(state, cause)}"

    def state_name(self, state: int, cause: int) -> str:
        return f"{self._state_names.get(state, state)} (cause {self._cause_names.get(cause, cause)})"

    def _rearm(self, frame, rod: float):
        """IDLE + 0 A answers until the shaker is READY and the driver not fail-safe (see the
        class doc). Returns the first sample frame after that."""
        t_start = self._now()
        deadline = t_start + self.rearm_timeout
        ready_since = None
        while True:
            self._tick("IDLE", None, 0.0, frame.counter)
            ok = self.shaker_state is not None and self.shaker_state[0] == self._ready and self.driver_failsafe == 0
            if ok:
                ready_since = ready_since or self._now()
                if self._now() - ready_since >= 0.02:  # a few samples in step with the bench
                    return frame
            else:
                ready_since = None
            if self._now() >= deadline:
                if self.shaker_state is not None and self.shaker_state[0] == self._interlock:
                    raise RigError(f"bench not ready: {self._shaker_text()} is latched; clear it with "
                                   "the bench's reset (an IDLE heartbeat after a mode change) and retry")
                if self.driver_failsafe:
                    raise RigError(f"bench not ready: the damper driver stays fail-safe after "
                                   f"{self.rearm_timeout:g} s of commands ({self._shaker_text()})")
                raise RigError(f"bench not ready after {self.rearm_timeout:g} s of re-arming: {self._shaker_text()}"
                               f"{'' if self.driver_failsafe is not None else ', no DRV_STATUS seen'}")
            frame = self._next_sample(self._now() + self.sample_timeout, idle_heartbeat=False)
            if frame is None:
                raise RigError(f"bench stopped answering while re-arming: no BENCH_FORCE for {self.sample_timeout:g} s")

    def play(self, schedule: BenchSchedule, progress: Callable[[int, int], None] | None = None) -> BenchRecord:
        """Re-arm the bench, then play ``schedule`` sample by sample; RigError when the bench
        does not answer, does not re-arm, or the rod never moved; BenchStopped on a signal."""
        self.playing = True
        try:
            return self._play(schedule, progress)
        finally:
            self.playing = False

    def _drain(self) -> None:
        """Frames queued while nobody read (the analysis between rounds): read and log them
        (bounded; never waits for the bus to go quiet)."""
        for _ in range(100_000):
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self.frames_received += 1
            if self.log is not None:
                self.log.frame(self._now(), msg.arbitration_id, msg.data, "rx", timestamp=msg.timestamp)
            if msg.timestamp and abs(time.time() - msg.timestamp) < 0.005:
                return

    def _play(self, schedule: BenchSchedule, progress) -> BenchRecord:
        n = schedule.samples
        force = np.full(n, np.nan)
        disp = np.full(n, np.nan)
        vel = np.full(n, np.nan)
        latency = np.full(n, np.nan)
        self._timing, self._shaker_log, self._k = [], [], 0
        self._drain()
        t_arm = self._now()
        first = self._next_sample(self._now() + self.start_timeout, idle_heartbeat=True)
        if first is None:
            raise RigError(
                f"bench does not answer: no valid BENCH_FORCE frame within {self.start_timeout:g} s "
                "(is `rig plant --model bench` running on this bus?)"
            )
        frame = self._rearm(first, float(schedule.rod_setpoint[0]))
        rearm_s = self._now() - t_arm
        self._timing, self._shaker_log, self._failsafe_at = [], [], []
        k = 0
        last_counter = frame.counter
        lost = 0
        report_every = max(int(self.rate), 1)
        wall = time.time
        while True:
            self._k = k
            force[k] = frame.values["FORCE"]
            disp[k] = frame.values["ROD_DISP"]
            vel[k] = frame.values["ROD_VEL"]
            self._tick("RUN", float(schedule.rod_setpoint[k]), float(schedule.current[k]), frame.counter)
            if frame.timestamp:
                latency[k] = wall() - frame.timestamp
            self.last_sample_t = self._now()
            self.samples_answered += 1
            if progress is not None and k % report_every == 0:
                progress(k, n)
            frame = self._next_sample(self._now() + self.sample_timeout, idle_heartbeat=False)
            if frame is None:
                raise RigError(
                    f"bench stopped answering at t={k / self.rate:.2f} s: no BENCH_FORCE for "
                    f"{self.sample_timeout:g} s ({self._shaker_text()})"
                )
            step = counter_delta(last_counter, frame.counter) or COUNTER_MODULO
            last_counter = frame.counter
            lost += step - 1
            k += step
            if k >= n:
                break
        # Leave the damper unpowered and the rod where the schedule ended.
        self._tick("IDLE", float(schedule.rod_setpoint[-1]), 0.0, frame.counter)
        self.last_sample_t = self._now()
        if progress is not None:
            progress(n, n)
        record = BenchRecord(self.rate, force, disp, vel, schedule.current.copy(), lost, latency,
                             timing=list(self._timing), shaker=list(self._shaker_log), rearm_s=rearm_s,
                             failsafe_at=list(self._failsafe_at))
        # where the shaker stopped following the drive (HOLD after a drive timeout: we were
        # descheduled for longer than its watchdog; or an interlock)
        running = by = None
        for k, st, _ in record.shaker:
            if st == self._running_state:
                running = k
            elif running is not None and st != self._ready:
                by = k
                break
        record.stopped_following = by
        check_rod_moved(record, schedule, self._shaker_text(),
                        [(k, self.state_name(st, c)) for k, st, c in record.shaker])
        return record

    def leave_safe(self) -> None:
        """One IDLE tick with 0 A and no drive (after a stop): the bench holds, then ramps home."""
        try:
            self._send("RIG_HEARTBEAT", {"MODE": "IDLE"})
            self._send("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 0.0, "SAMPLE_ECHO": 0})
        except Exception:  # the bus may be gone; the driver watchdog then makes it safe
            pass


def check_rod_moved(record: BenchRecord, schedule: BenchSchedule, shaker: str = "",
                    changes: Sequence[tuple[int, str]] = ()) -> None:
    """RigError when the rod did not follow the drive: a record of a rod standing still says
    nothing about the damper, and the fit would blame the data."""
    end = record.stopped_following if record.stopped_following and record.stopped_following > record.rate else None
    commanded = float(np.ptp(schedule.rod_setpoint[:end]))
    measured = record.rod_disp[:end][np.isfinite(record.rod_disp[:end])]
    moved = float(np.ptp(measured)) if measured.size else 0.0
    if commanded > 1e-3 and moved < 0.2 * commanded:
        states = ", ".join(f"{name} at t={k / record.rate:.2f} s" for k, name in list(changes)[:4])
        raise RigError(
            f"the rod never moved: {moved * 1e3:.2f} mm of travel for {commanded * 1e3:.1f} mm commanded "
            f"({shaker}{'; shaker states: ' + states if states else ''}); no result reported")


@dataclass
class LagCalibration:
    """What the lag analysis takes from a test's settled windows: the viscous coefficient
    and the force curve |F|(I) (quadratic) whose shape sets each step's factor b."""

    cs: float
    curve: tuple[float, float, float]
    residual_median_n: float | None = None


def _step_window(record: BenchRecord, event, cs: float):
    """(event, t, coil force, samples lost) of one step: half a hold before it, the hold after."""
    lo = max(event.sample - event.hold_samples // 2, 0)
    hi = min(event.sample + event.hold_samples, record.force.size)
    f = record.force[lo:hi] - cs * record.rod_vel[lo:hi]
    ok = np.isfinite(f)
    return event, (np.arange(lo, hi) / record.rate)[ok], f[ok], int((~ok).sum())


def _step_windows(record: BenchRecord, schedule: BenchSchedule, cs: float):
    return [_step_window(record, event, cs) for event in schedule.steps]


def lag_calibration(record: BenchRecord, schedule: BenchSchedule, damage: list | None = None,
                    more: Sequence = ()) -> LagCalibration:
    """cs from the settled windows against the measured rod velocity (the rod's speed ripples
    under a quantised setpoint), then the settled force before and after every step gives
    the force curve |F|(I). Only the steps without timing damage (`damage`, as
    `step_damage` gives it) count, with those of further rounds (`more`: (record, schedule,
    damage) triples), as long as they still cover three current levels."""
    rounds = [(record, schedule, damage)] + list(more)

    def windows(clean_only: bool):
        out = []
        for rec, sched, dmg in rounds:
            for j, event in enumerate(sched.steps):
                if clean_only and dmg is not None and dmg[j]:
                    continue
                out.append((rec, sched, event))
        return out

    chosen = windows(True)
    if len({e.current_from for _, _, e in chosen} | {e.current_to for _, _, e in chosen}) < 3:
        chosen = windows(False)
    settle = int(0.1 * record.rate)
    settled_f, settled_v = [], []
    for rec, _, event in chosen:
        for k0 in (event.sample - settle, event.sample + event.hold_samples - settle):
            if k0 >= 0:
                settled_f.append(rec.force[k0:k0 + settle])
                settled_v.append(rec.rod_vel[k0:k0 + settle])
    cs = within_window_slope(settled_f, settled_v)
    levels_i, levels_f = [], []
    try:
        for rec, _sched, event in chosen:
            _, tw, fw, _ = _step_window(rec, event, cs)
            before, after = settled_forces(tw, fw, event.sample / rec.rate)
            levels_i += [event.current_from, event.current_to]
            levels_f += [abs(before), abs(after)]
        curve = coulomb_curve(np.array(levels_i), np.array(levels_f))
    except ValueError as exc:
        raise RigError(f"lag test record cannot be analysed: {exc}") from None
    return LagCalibration(cs, curve)


def analyse_lag_record(record: BenchRecord, schedule: BenchSchedule,
                       calibration: LagCalibration | None = None, strict: bool = True) -> list:
    """Lag figures of every step of a lag-test record (NoResponseError -> RigError).

    First pass (`lag_calibration`, unless given): cs and the force curve from the settled
    windows. Second pass: each step's lag fitted with that curve's shape factor. With
    ``strict=False`` a step that cannot be analysed gives its one-line reason (a str) in its
    place instead of an error (a damaged step of a repeat round, say).
    """
    cal = calibration or lag_calibration(record, schedule)
    steps: list[StepLag | str] = []
    for event, tw, fw, _ in _step_windows(record, schedule, cal.cs):
        try:
            steps.append(analyse_step(tw, fw, event.sample / record.rate, event.current_from, event.current_to,
                                      shape=bingham_shape(cal.curve, event.current_from, event.current_to)))
        except NoResponseError as exc:
            msg = f"{exc} at t={event.sample / record.rate:.2f} s; no lag reported"
            if strict:
                raise RigError(msg) from None
            steps.append(msg)
        except ValueError as exc:
            msg = f"step at t={event.sample / record.rate:.2f} s cannot be analysed: {exc}"
            if strict:
                raise RigError(msg) from None
            steps.append(msg)
    return steps


DAMAGE_REASONS = {
    "late_sample": "the plant stepped the step's sample without its command (DAQ_TIMING)",
    "late_answer": "our answer to the step's sample left after the step deadline (a bench without DAQ_TIMING)",
    "overrun": "the plant's clock overran in the step's window (DAQ_TIMING)",
    "gap": "samples lost in the step's window",
    "no_fit": "the step's force response could not be fitted (no response, or no 90 % crossing)",
    "shaker_hold": "the shaker stopped following the drive (HOLD or INTERLOCK) before the step's window ended",
    "driver_failsafe": "the damper driver was fail-safe (watchdog) in the step's window",
    "residual": f"fit residual over {RESIDUAL_OUTLIER:g}x the test's median",
    "dead_time_outlier": f"dead time more than {DEAD_TIME_OUTLIER_S * 1e3:g} ms from the median of its transition "
                         "(a command that acted a sample late)",
}


def step_damage(record: BenchRecord, schedule: BenchSchedule, steps: list[StepLag] | None = None,
                residual_median_n: float | None = None) -> list[list[str]]:
    """Why each step of a played lag test cannot be trusted (empty list: it can).

    A current step acts on the bench only when the command that answers the step's sample is
    in before the plant steps that sample: the plant's late samples (DAQ_TIMING, exact where
    it names the sample, a span where several fell in one report), our own answer latency
    beyond one period, clock overruns and lost samples in the step's window, and a fit
    residual [N] far above the median (`RESIDUAL_OUTLIER`; only with `steps`: the timing
    checks need no fit, so a test can repeat damaged steps before it is analysed).
    """
    known, spans, _, _ = record.late_samples()
    overrun_at = []
    prev = None
    k_prev = 0
    for k, values in record.timing:
        if prev is not None and (int(values["OVERRUNS"]) - int(prev["OVERRUNS"])) % 256:
            overrun_at.append((k_prev - 1, k - 2))
        prev, k_prev = values, k
    deadline = 1.0 / record.rate - LATE_MARGIN_S
    residual_n: list[float | None] = ([s.fit_rms * abs(s.force_change) for s in steps] if steps
                                      else [None] * len(schedule.steps))
    median = residual_median_n if residual_median_n is not None or not steps \
        else float(np.median([r for r in residual_n if r is not None]))
    out = []
    for event, res in zip(schedule.steps, residual_n):
        k = event.sample
        lo, hi = k - event.hold_samples // 2, k + event.hold_samples
        why = []
        if k in known or any(a <= k <= b for a, b in spans):
            why.append("late_sample")
        # our own latency only where the bench sends no DAQ_TIMING: the plant knows (in
        # lockstep it waits for the answer, however late)
        lat = record.answer_latency[k] if record.answer_latency is not None and not record.timing else np.nan
        if np.isfinite(lat) and lat > deadline:
            why.append("late_answer")
        # an overrun re-phases the plant's clock: the drive and current commands around it
        # went stale by several samples (the rod's speed dips); it matters in the windows the
        # fit reads: the 0.1 s before the step and the response after it
        if any(a <= k + int(0.15 * record.rate) and k - int(0.1 * record.rate) <= b for a, b in overrun_at):
            why.append("overrun")
        if not np.all(np.isfinite(record.force[max(lo, 0):hi])):
            why.append("gap")
        if record.stopped_following is not None and record.stopped_following <= hi:
            why.append("shaker_hold")
        if any(lo - 5 <= f <= hi for f in record.failsafe_at):  # DRV_STATUS every 5 samples
            why.append("driver_failsafe")
        if res is not None and median and res > RESIDUAL_OUTLIER * median:
            why.append("residual")
        out.append(why)
    return out


def lag_result(steps: list[StepLag], rate: float, repeats: int) -> dict:
    """The result file `rig run --lag-file` takes: summary per transition and a lag model."""
    model = lag_model_from_steps(steps)
    summary = summarise_lags(steps)
    rising = [s.t63 for s in steps if s.rising]
    falling = [s.t63 for s in steps if not s.rising]
    return {
        "kind": "rig.bench.identify-lag",
        "definition": LAG_DEFINITION,
        "rate_hz": rate,
        "repeats": repeats,
        "transitions": summary,
        "lag_model": asdict(model),
        # Controller I's tau: the mean response lag over rising and falling steps [s].
        "tau_s": float(np.mean(rising + falling)),
        "rise_t63_s": float(np.mean(rising)),
        "fall_t63_s": float(np.mean(falling)),
        "steps": [s.as_dict() for s in steps],
    }


def lag_table(summary: dict) -> str:
    """Table 4.4-like text: per transition mean +- std [ms] of each figure, the chapter's t63 beside."""
    head = f"{'transition':>10} " + " ".join(f"{f:>15}" for f in LAG_FIGURES) + f" {'chapter τ':>10}"
    lines = [head, "-" * len(head)]
    order = sorted(summary, key=lambda lab: (not lab.startswith("0-"), lab))
    for label in order:
        row = summary[label]
        cells = " ".join(f"{row[f]['mean'] * 1e3:7.2f}±{row[f]['std'] * 1e3:5.2f}ms"[:15].rjust(15) for f in LAG_FIGURES)
        printed = CHAPTER_TABLE_4_4_MS.get(label)
        lines.append(f"{label:>10} {cells} {printed if printed is not None else '':>10}")
    return "\n".join(lines)


def plot_lag_steps(items: list[tuple[BenchRecord, object, StepLag]], out_dir: Path) -> list[Path]:
    """One PNG per transition: every kept step's normalised force response (items: record,
    StepEvent, StepLag) and the mean fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    by_label: dict[str, list[tuple]] = {}
    for record, event, step in items:
        by_label.setdefault(step.label, []).append((record, event, step))
    paths = []
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, group in by_label.items():
        ax.clear()
        for record, event, step in group:
            t = record.t
            lo = max(event.sample - 10, 0)
            hi = min(event.sample + min(event.hold_samples, int(0.2 * record.rate)), record.force.size)
            ts = (t[lo:hi] - event.sample / record.rate) * 1e3
            f = record.force[lo:hi]
            f_before = np.nanmean(record.force[event.sample - int(0.1 * record.rate):event.sample])
            ax.plot(ts, (f - f_before) / step.force_change, ".", ms=3, alpha=0.6)
        steps = [s for _, _, s in group]
        mean_dead = np.mean([s.dead_time for s in steps])
        mean_tc = np.mean([s.time_constant for s in steps])
        mean_shape = np.mean([s.shape for s in steps])
        tf = np.linspace(0, 0.2, 400)
        ax.plot(tf * 1e3, force_response(tf, mean_dead, mean_tc, mean_shape), "k-", lw=1.5,
                label=f"fit: dead {mean_dead * 1e3:.1f} ms + T {mean_tc * 1e3:.1f} ms")
        t63 = np.mean([s.t63 for s in steps])
        ax.axvline(t63 * 1e3, color="r", ls="--", lw=1, label=f"t63 = {t63 * 1e3:.1f} ms")
        ax.axhline(0.63, color="grey", lw=0.5)
        ax.set_xlim(-20, 200)
        ax.set_xlabel("time after the commanded step [ms]")
        ax.set_ylabel("normalised force change [-]")
        ax.set_title(f"MR damper current step {label} ({len(group)} steps kept)")
        ax.legend(loc="lower right")
        ax.grid(True, alpha=0.3)
        path = out_dir / f"lag_{label.replace('.', 'p')}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        paths.append(path)
    plt.close(fig)
    return paths


def damper_result(fit: BinghamFit, currents) -> dict:
    """The result file `rig run --damper FILE` and the plant config take: the Bingham
    parameters (eq. 4.32) with the current range they were identified over."""
    return {"kind": "rig.bench.identify-damper", "cs": fit.cs, "a1": fit.a1, "a2": fit.a2, "a3": fit.a3,
            "i_min": float(min(currents)), "i_max": float(max(currents)),
            "r_squared": fit.r_squared, "rms_residual_n": fit.rms_residual, "samples": fit.samples,
            "currents_a": [float(c) for c in currents]}


def load_damper_result(path: str | Path):
    """BinghamParams from a `rig identify-damper` result file (damper.json); RigError with
    one line when it is not one or its values are not a damper."""
    from controllers.params import BinghamParams

    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise RigError(f"cannot read damper file {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise RigError(f"damper file {path} is not JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict) or data.get("kind") != "rig.bench.identify-damper":
        raise RigError(f"damper file {path} is not a `rig identify-damper` result")
    keys = ("cs", "a1", "a2", "a3", "i_min", "i_max")
    vals = {k: data.get(k) for k in keys}
    bad = [k for k, v in vals.items() if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)]
    if bad:
        raise RigError(f"damper file {path}: missing or bad {', '.join(bad)}")
    try:
        return BinghamParams(**{k: float(v) for k, v in vals.items() if v is not None})
    except ValueError as exc:
        raise RigError(f"damper file {path}: {exc}") from None


def force_velocity_data(record: BenchRecord, schedule: BenchSchedule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(velocity [m/s], current [A], force [N]) from the settled windows of a force-velocity test."""
    vel, cur, frc = [], [], []
    for k0, k1, current in schedule.windows:
        v = record.rod_vel[k0:k1]
        f = record.force[k0:k1]
        ok = np.isfinite(v) & np.isfinite(f)
        vel.append(v[ok])
        frc.append(f[ok])
        cur.append(np.full(int(ok.sum()), current))
    return np.concatenate(vel), np.concatenate(cur), np.concatenate(frc)


def plot_force_velocity(vel, cur, frc, fit: BinghamFit, path: Path) -> Path:
    """Force-velocity plot per current with the fitted Bingham curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 5))
    for current in np.unique(cur):
        sel = cur == current
        (line,) = ax.plot(vel[sel] * 1e3, frc[sel], ".", ms=2, alpha=0.4)
        vv = np.linspace(vel.min(), vel.max(), 400)
        ff = fit.cs * vv + (fit.a1 * current**2 + fit.a2 * current + fit.a3) * np.sign(vv)
        ax.plot(vv * 1e3, ff, "-", color=line.get_color(), lw=1.2, label=f"{current:.1f} A")
    ax.set_xlabel("rod velocity [mm/s]")
    ax.set_ylabel("damper force [N]")
    ax.set_title(f"Bingham fit: cs={fit.cs:.0f} N s/m, a1={fit.a1:.1f}, a2={fit.a2:.1f}, a3={fit.a3:.1f} "
                 f"(R²={fit.r_squared:.4f})", fontsize=9)
    ax.legend(title="coil current")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
