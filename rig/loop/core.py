"""The loop's pure core: inputs and the time in, what to do out. No clock, no bus, no files.

Every input is a method that takes the loop time t [s] and returns an :class:`Output` (the
frames to send, the command and the sample it answers, the events to log, the next deadline,
whether the run is done), in the manner of opendbc's ``CarInterface.update(CC, CS, now)``:

- :meth:`LoopCore.start` (t): the loop starts; the first deadline is now (a lockstep plant waits
  for a heartbeat);
- :meth:`LoopCore.on_frame` (frame, t): a frame the codec accepted (rig.wire.codec.Frame);
- :meth:`LoopCore.on_drop` (name, t): a frame the codec refused (its message name, or None);
- :meth:`LoopCore.on_deadline` (t, plant_gone): the deadline passed with no frame (the shell's
  receive timed out); ``plant_gone`` is the shell's one-line reason when the plant process it
  started has exited;
- :meth:`LoopCore.on_stop` (why, t), :meth:`LoopCore.on_fault` (reason, message, t, source),
  :meth:`LoopCore.on_send_error` (message, t): an operator's stop, a fault the shell found
  (wall-time limit, log write error, second sender), a send of the last output that failed.

The core owns the sample assembler (rig.loop.sample), the safety and mode machine
(rig.loop.safety: every mode change), the control laws per corner, the drive profile, the
next-deadline rule and "done". Its frames are encoded by the codec it is given (the DBC's
layouts, rig.wire.codec.Codec), so the shell (rig.loop.shell) only receives, logs, sends and keeps the
clock, and the replay (rig.loop.replay) feeds a log's inputs to a fresh core and compares the
frames.

Per DAQ sample the core feeds the safety machine, runs the control law per corner (a
CornerControl each: estimator + law + Bingham inverse; or one VehicleControl), steps the drive
profile (RUN) or ramps it to neutral (SAFE, ESTOP), and sends RIG_HEARTBEAT, RIG_DRIVE_CMD,
RIG_DAMPER_CMD (last; SAMPLE_ECHO = the sample's counter). A deadline with no sample is a
missed period (sensor timeout -> SAFE) answered with the held commands; before the first
sample it is an idle tick (heartbeat only).

Mode sequence: IDLE until a sample and both status frames (DRV_STATUS, SHAKER_STATUS) have
been seen; ARMED (drive at the profile's first point, fail-safe current, estimators
converging) for ``arm_periods``; RUN while the profile plays; then done (IDLE) or, on a
trip, SAFE/ESTOP with the fail-safe current while the drive ramps to neutral (done when the
ramp has had its periods). A trip before the first sample, or no sample within
``start_timeout``, ends the run at the next deadline. Once done (played, stopped or
ended before the first sample), frames and deadlines get nothing (the shell stops calling).

Next deadline (one rule, :meth:`LoopCore._schedule`): after a sample, the rest of a sample
already started gets ``partial_wait`` (lockstep: ``lockstep_timeout``, real time: half a
period); the next sample ``lockstep_timeout`` in lockstep while not tripped (the plant may be
slow, not gone), else 1.5 periods; after a missed period the same, with one period; after an
idle tick one period. A frame of a started sample pulls the deadline in to ``partial_wait``.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from rig import CORNERS
from rig.loop.safety import Mode, Safety, SafetyLimits, ramp_factor
from rig.loop.sample import Sample, SampleAssembler

if TYPE_CHECKING:
    from can import Message

    from rig.wire.codec import Frame

DRIVE_SIGNALS = tuple(f"POST_SETPOINT_{c}" for c in CORNERS)
CURRENT_SIGNALS = tuple(f"COIL_CURRENT_{c}" for c in CORNERS)
COMMAND_FRAMES = ("RIG_HEARTBEAT", "RIG_DRIVE_CMD", "RIG_DAMPER_CMD")
"""One tick's frames, in send order."""
STATUS_FRAMES = ("DRV_STATUS", "SHAKER_STATUS", "DRV_LATCH")
"""Frames that go to the safety machine (the rest go to the sample assembler)."""
BODY_FRAME = "DAQ_ACCEL_BODY"
CORE_FAILS = ("lost_plant", "no_plant")
"""``fail`` event reasons the core decides itself (at a deadline); other fails are the shell's."""


class CornerControl(Protocol):
    """One corner's controller: estimator, law and inverse. ``step`` gets the corner's
    measurements (rig.loop.sample.Sample.corner) and returns (current [A], wanted force [N],
    estimate tuple); ``passive`` is told the current applied while the law is not in charge
    (so its estimator and command history stay true)."""

    def step(self, meas: dict[str, float]) -> tuple[float, float, tuple[float, ...]]: ...

    def passive(self, meas: dict[str, float] | None, current: float) -> tuple[float, ...]: ...


class VehicleControl(Protocol):
    """A whole-car controller (rig.loop.control.FullCarController): the four corners' measurements
    at once, FL FR RL RR; iterable as four per-corner views."""

    def step_all(self, meas: list[dict[str, float]]) -> tuple[list[float], list[float], list[tuple[float, ...]]]: ...

    def passive_all(self, meas: list[dict[str, float]] | None, currents) -> list[tuple[float, ...]]: ...

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[CornerControl | None]: ...


class CommandCodec(Protocol):
    """What the core needs of rig.wire.codec.Codec: positional encoders built from the DBC."""

    def encoder(self, name: str, signals: Sequence[str]) -> Callable[..., Message]: ...


@dataclass
class Command:
    """What the loop sends for one tick."""

    mode: Mode
    drive: tuple[float, ...]                      # post setpoints [m], FL FR RL RR
    currents: tuple[float, ...]                   # coil currents [A], FL FR RL RR
    echo: int                                     # SAMPLE_ECHO (sample counter mod 16)
    sample: int                                   # loop sample index (-1 before the first)
    step: int                                     # profile step played (-1 outside RUN)
    forces: tuple[float, ...] = ()                # wanted forces [N] (RUN only)
    estimates: tuple[tuple[float, ...], ...] = ()  # per-corner estimator states


@dataclass(frozen=True)
class Event:
    """Something to log as a /rig/event record ``{"kind": kind, **fields}``: ``mode`` (from, to
    and, into SAFE/ESTOP, the trip's reason and message), ``trip`` (reason, message, mode,
    source), ``fail`` (a fault the core found at a deadline: CORE_FAILS), ``idle_tick``."""

    kind: str
    fields: Mapping[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.fields}


@dataclass(slots=True)
class Output:
    """What to do after one input.

    ``frames``: to send now, in order (encoded: can.Message; a list); ``command``: the tick's command
    (None when only a heartbeat or nothing is sent); ``sample``: the DAQ sample it answers
    (None for a missed period); ``flushed``: that sample was closed incomplete (its last frame
    dropped, or the wait for it timed out); ``events``: to log, in order; ``deadline``: loop
    time [s] of the next :meth:`LoopCore.on_deadline` if no frame comes first; ``done``: the
    run is over; ``assembling``: a sample has some of its frames (no slow I/O until it is
    answered); ``mode``: the mode now."""

    deadline: float
    done: bool
    mode: Mode
    assembling: bool = False
    frames: Sequence[Message] = ()
    command: Command | None = None
    sample: Sample | None = None
    flushed: bool = False
    events: tuple[Event, ...] = ()

    @property
    def tripped(self) -> bool:
        return self.mode in (Mode.SAFE, Mode.ESTOP)


@dataclass
class CoreConfig:
    """rate [Hz]; limits: safety limits in periods; clock 'lockstep' or 'realtime' (the
    deadline rule, module doc); lockstep_timeout [s] without a sample before a missed period
    counts in lockstep (the plant may be slow, not gone); start_timeout [s] for the first
    sample."""

    rate: float = 500.0
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    clock: str = "lockstep"
    lockstep_timeout: float = 0.25
    start_timeout: float = 5.0

    def __post_init__(self) -> None:
        if self.clock not in ("lockstep", "realtime"):
            raise ValueError(f"unknown clock {self.clock!r}; expected realtime or lockstep")


@dataclass(frozen=True)
class CoreCounts:
    """Samples closed incomplete (a frame lost), samples skipped (counter gaps), frames that
    came after their sample was closed."""

    incomplete_samples: int
    skipped_samples: int
    late_frames: int


class ProfileRows:
    """The drive profile's rows as tuples of floats [m], converted one row at a time when the
    core plays it: a list of tuples of an hour at 500 Hz would hold ~440 MB beside the
    profile's own 58 MB array."""

    __slots__ = ("_rows",)

    def __init__(self, rows: Sequence[Sequence[float]]) -> None:
        self._rows = np.ascontiguousarray(np.asarray(rows, dtype=float))
        if self._rows.ndim != 2:
            raise ValueError(f"drive profile must be rows of post setpoints, got shape {self._rows.shape}")

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, index: int) -> tuple[float, ...]:
        return tuple(self._rows[index].tolist())


class LoopCore:
    """Deterministic controller core (module doc). ``profile`` is a sequence of post setpoint
    rows (4 values [m], one per sample); ``controls`` one CornerControl per corner, or None
    for a corner the plant does not drive (it gets ``idle_current`` [A] while running), or
    one VehicleControl for the whole car; ``codec`` encodes the frames (rig.wire.codec.Codec)."""

    def __init__(self, profile: Sequence[Sequence[float]], controls: Sequence[CornerControl | None] | VehicleControl,
                 config: CoreConfig | None = None, idle_current: float = 0.0, *, codec: CommandCodec) -> None:
        self.config = config or CoreConfig()
        self.vehicle: VehicleControl | None = controls if hasattr(controls, "step_all") else None  # type: ignore[assignment]
        if len(controls) != len(CORNERS):
            raise ValueError(f"need {len(CORNERS)} corner controls, got {len(controls)}")
        if len(profile) == 0:
            raise ValueError("empty drive profile")
        self.profile = ProfileRows(profile)
        self.controls = list(controls)
        self.idle_current = float(idle_current)
        self.period = 1.0 / self.config.rate
        self.lockstep = self.config.clock == "lockstep"
        self.partial_wait = self.config.lockstep_timeout if self.lockstep else 0.5 * self.period
        self.codec = codec
        self._enc_heartbeat = codec.encoder("RIG_HEARTBEAT", ("MODE",))
        self._enc_drive = codec.encoder("RIG_DRIVE_CMD", DRIVE_SIGNALS)
        self._enc_damper = codec.encoder("RIG_DAMPER_CMD", (*CURRENT_SIGNALS, "SAMPLE_ECHO"))
        self.safety = Safety(self.config.limits, self.period)
        self._assembler = SampleAssembler()
        self._step_index = -1
        self._done = False
        self._last_drive: tuple[float, ...] = self.profile[0]
        self._drive_at_trip: tuple[float, ...] | None = None
        self._last_sample: Sample | None = None
        self._t_start: float | None = None
        self._deadline = 0.0
        self._tick: tuple[float, str] = (0.0, "start")  # time and kind of the last tick (the deadline's base)
        self._modes_reported = 0
        self._trips_reported = 0
        self._finished = False  # finished and the mode as of the last full output (the hot path's)
        self._mode = Mode.IDLE

    # -- inputs ------------------------------------------------------------------------------
    def start(self, t: float) -> Output:
        """The loop starts at t: the first deadline is t (a heartbeat at once)."""
        self._t_start = t
        self._tick = (t, "start")
        self._schedule()
        return self._output(())

    def on_frame(self, frame: Frame, t: float) -> Output:
        """A frame the codec accepted, at loop time t. Status frames go to the safety machine;
        DAQ frames to the assembler; a completed sample is answered."""
        if self._done:
            return self._output(())
        name = frame.name
        if name in STATUS_FRAMES:
            safety = self.safety
            if name == "DRV_STATUS":
                safety.on_drv_status(frame.values)
            elif name == "SHAKER_STATUS":
                safety.on_shaker_status(frame.values)
            else:
                safety.on_drv_latch(frame.values)
            self._pull_in(t)
            return self._output(self._changes(name))
        sample = self._assembler.add(frame, t)
        if sample is None:  # the hot path (4 of a sample's 5 frames): no state but the deadline changed
            pending = self._assembler.pending
            if pending and self._deadline > t + self.partial_wait:
                self._deadline = t + self.partial_wait
            return Output(self._deadline, self._finished, self._mode, pending)
        return self._answer(sample, t, flushed=False)

    def on_drop(self, name: str | None, t: float) -> Output:
        """A frame the codec refused (``name`` its message, None for no rig frame): a sample's
        last frame dropped closes that sample now (answered incomplete)."""
        if name == BODY_FRAME and self._assembler.pending and not self._done:
            sample = self._assembler.flush(t)
            assert sample is not None  # a sample was pending
            return self._answer(sample, t, flushed=True)
        return self._output(())

    def on_deadline(self, t: float, plant_gone: str | None = None) -> Output:
        """The deadline passed with no frame: close a partial sample; else (a plant that has
        gone trips SAFE) before the first sample an idle heartbeat, the start timeout or, once
        tripped, the end; after it a missed period with the held commands."""
        if self._done:
            return self._output(())
        if self._assembler.pending:
            sample = self._assembler.flush(t)
            assert sample is not None  # a sample was pending
            return self._answer(sample, t, flushed=True)
        safety = self.safety
        events: list[Event] = []
        if plant_gone and not safety.tripped:
            events.append(Event("fail", {"reason": "lost_plant", "message": plant_gone}))
            safety.fail("lost_plant", plant_gone)
        if self._last_sample is None:
            assert self._t_start is not None, "start() first"
            if t - self._t_start > self.config.start_timeout and not safety.tripped:
                events.append(Event("fail", {"reason": "no_plant"}))
                safety.fail("no_plant", f"no DAQ sample from the plant within "
                            f"{self.config.start_timeout:.0f} s: is a plant on the bus?")
            if safety.tripped:
                self._done = True
                self._tick = (t, "end")
                self._schedule()
                return self._output((*events, *self._changes("loop")))
            self._tick = (t, "idle")
            self._schedule()
            return self._output((*events, *self._changes("loop"), Event("idle_tick")),
                                frames=[self._enc_heartbeat((int(safety.mode),))])
        events += self._changes("loop")
        safety.on_missed()
        safety.advance(True)
        cmd = self._held_command(safety.mode)
        self._tick = (t, "missed")
        self._schedule()
        return self._output((*events, *self._changes("missed")), self._frames(cmd), cmd)

    def on_stop(self, why: str, t: float) -> Output:
        """An orderly stop asked for (Ctrl-C, SIGTERM): SAFE with the drive ramped down; done
        at once if nothing ran yet (IDLE)."""
        idle = self.safety.mode == Mode.IDLE
        self.safety.stop("interrupted", f"interrupted by {why}: drive ramped down")
        if idle:
            self._done = True
        return self._output(self._changes("signal"))

    def on_fault(self, reason: str, message: str, t: float, source: str = "loop",
                 mode: Mode = Mode.SAFE) -> Output:
        """A fault the shell found (wall-time limit, log write error, a second sender on the
        bus): trip ``mode`` (nothing if already tripped)."""
        self.safety.fail(reason, message, mode)
        return self._output(self._changes(source))

    def on_send_error(self, message: str, t: float) -> Output:
        """Sending the last output's frames failed: trip SAFE (reason ``bus_error``); that
        output's deadline follows the tripped rule."""
        self.safety.fail("bus_error", message)
        self._schedule()
        return self._output(self._changes("bus"))

    # -- read-only state ---------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """The run is over: profile played, or a trip's ramp-down has ended."""
        return self._done or self.safety.ramp_done

    @property
    def counts(self) -> CoreCounts:
        asm = self._assembler
        return CoreCounts(asm.incomplete, asm.skipped, asm.late)

    def outcome(self) -> tuple[str, str, Mode]:
        """(exit reason, one-line message, final mode): ``completed`` or the trip's."""
        trip = self.safety.trip
        if trip is None:
            return "completed", "profile played", self.safety.mode
        return trip.reason, trip.message, self.safety.mode

    # -- internals ---------------------------------------------------------------------------
    def _answer(self, sample: Sample, t: float, flushed: bool) -> Output:
        """Compute and send the command answering ``sample``."""
        self._last_sample = sample
        safety = self.safety
        safety.on_sample(sample)
        safety.advance(True)
        cmd = self._sample_command(sample)
        self._tick = (t, "sample")
        self._schedule()
        return self._output(self._changes("sample"), self._frames(cmd), cmd, sample, flushed)

    def _sample_command(self, sample: Sample) -> Command:
        safety = self.safety
        if safety.mode != Mode.RUN:
            return self._passive_command(sample, safety.mode)
        self._step_index += 1
        if self._step_index >= len(self.profile):
            self._done = True
            safety.complete()
            return self._passive_command(sample, safety.mode)
        drive = self.profile[self._step_index]
        self._last_drive = drive
        if self.vehicle is not None:
            car_currents, car_forces, car_estimates = self.vehicle.step_all([sample.corner(c) for c in CORNERS])
            return Command(Mode.RUN, drive, tuple(car_currents), sample.counter, sample.index,
                           self._step_index, tuple(car_forces), tuple(car_estimates))
        currents: list[float] = []
        forces: list[float] = []
        estimates: list[tuple[float, ...]] = []
        for corner, control in zip(CORNERS, self.controls):
            if control is None:  # corner not driven by this plant (quarter: FL only)
                currents.append(self.idle_current)
                forces.append(0.0)
                estimates.append(())
                continue
            current, force, estimate = control.step(sample.corner(corner))
            currents.append(current)
            forces.append(force)
            estimates.append(estimate)
        return Command(Mode.RUN, drive, tuple(currents), sample.counter, sample.index,
                       self._step_index, tuple(forces), tuple(estimates))

    def _held_command(self, mode: Mode) -> Command:
        """A missed period's command: the outputs held (or ramped), the last sample's echo."""
        drive, currents = self._outputs(mode)
        sample = self._last_sample
        return Command(mode, drive, currents, sample.counter if sample else 0, sample.index if sample else -1, -1)

    def _outputs(self, mode: Mode) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(drive, currents) of a tick the law does not compute."""
        fs = self.config.limits.failsafe_current
        currents = (fs, fs, fs, fs)
        if mode in (Mode.SAFE, Mode.ESTOP):
            if self._drive_at_trip is None:
                self._drive_at_trip = self._last_drive  # ramp from the last setpoint sent
            k = ramp_factor(self.safety.periods_in_mode, self.config.limits.ramp_periods)
            drive = tuple(v * k for v in self._drive_at_trip)
        elif mode == Mode.IDLE and self._done:
            drive = (0.0, 0.0, 0.0, 0.0)
        else:
            drive = self.profile[0] if self._step_index < 0 else self._last_drive
        return drive, currents

    def _passive_command(self, sample: Sample, mode: Mode) -> Command:
        drive, currents = self._outputs(mode)
        if self.vehicle is not None:
            estimates = tuple(self.vehicle.passive_all([sample.corner(c) for c in CORNERS], currents))
        else:
            estimates = tuple(() if control is None else control.passive(sample.corner(corner), currents[i])
                              for i, (corner, control) in enumerate(zip(CORNERS, self.controls)))
        return Command(mode, drive, currents, sample.counter, sample.index, -1, (), estimates)

    def _frames(self, cmd: Command) -> list[Message]:
        """Heartbeat, drive and damper command of one tick, in that order (COMMAND_FRAMES)."""
        return [self._enc_heartbeat((int(cmd.mode),)), self._enc_drive(cmd.drive),
                self._enc_damper((*cmd.currents, cmd.echo))]

    def _schedule(self) -> None:
        """The next deadline from the last tick and the state now (module doc)."""
        t, kind = self._tick
        if kind in ("start", "end"):
            self._deadline = t
        elif kind == "idle":
            self._deadline = t + self.period
        elif kind == "sample" and self._assembler.pending:
            self._deadline = t + self.partial_wait  # the rest of a sample already started
        elif self.lockstep and not self.safety.tripped:
            self._deadline = t + self.config.lockstep_timeout
        else:
            self._deadline = t + (1.5 if kind == "sample" else 1.0) * self.period

    def _pull_in(self, t: float) -> None:
        """A frame that completed nothing: a started sample's rest waits ``partial_wait`` at most."""
        if self._assembler.pending and self._deadline > t + self.partial_wait:
            self._deadline = t + self.partial_wait

    def _changes(self, source: str) -> tuple[Event, ...]:
        """Events for the mode changes and trips since the last call: a ``mode`` record per
        change (into SAFE/ESTOP with the trip's reason), a ``trip`` record per trip."""
        safety = self.safety
        out: list[Event] = []
        transitions = safety.transitions
        while self._modes_reported < len(transitions):
            old = transitions[self._modes_reported - 1][1] if self._modes_reported else Mode.IDLE
            new = transitions[self._modes_reported][1]
            self._modes_reported += 1
            fields: dict[str, Any] = {"from": old.name, "to": new.name}
            trip = safety.trip
            if trip is not None and new in (Mode.SAFE, Mode.ESTOP):
                fields.update(reason=trip.reason, message=trip.message)
            out.append(Event("mode", fields))
        trips = safety.trips
        while self._trips_reported < len(trips):
            trip = trips[self._trips_reported]
            self._trips_reported += 1
            out.append(Event("trip", {"reason": trip.reason, "message": trip.message, "mode": trip.mode.name,
                                      "source": source}))
        return tuple(out)

    def _output(self, events: tuple[Event, ...], frames: Sequence[Message] = (), command: Command | None = None,
                sample: Sample | None = None, flushed: bool = False) -> Output:
        self._finished = finished = self.finished
        self._mode = mode = self.safety.mode
        return Output(self._deadline, finished, mode, self._assembler.pending, frames, command, sample, flushed, events)
