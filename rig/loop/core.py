"""The loop's deterministic core: frames in, commands out, no clock and no bus.

Per DAQ sample (rig.loop.sample.Sample) the core
1. feeds the safety state machine (rig.loop.safety),
2. estimates and runs the control law per corner (a CornerControl each: estimator + law +
   Bingham inverse), giving a wanted force [N] and a coil current [A],
3. steps the drive profile (RUN) or ramps it to neutral (SAFE, ESTOP),
and returns a :class:`Command`: heartbeat mode, post setpoints [m], coil currents [A] and
SAMPLE_ECHO. The real-time loop (rig.loop.shell) and the replay (rig.loop.replay) drive the same core,
so a replay of the received frames reproduces the commands exactly.

Mode sequence: IDLE until a sample and both status frames (DRV_STATUS, SHAKER_STATUS) have
been seen; ARMED (drive at the profile's first point, fail-safe current, estimators
converging) for ``arm_periods``; RUN while the profile plays; then done (IDLE) or, on a
trip, SAFE/ESTOP with the fail-safe current while the drive ramps to neutral.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from rig import CORNERS
from rig.loop.safety import Mode, Safety, SafetyLimits, ramp_factor
from rig.loop.sample import Sample, SampleAssembler

if TYPE_CHECKING:
    from rig.wire.codec import Frame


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
    from_sample: bool = True                      # False: a missed-sample (timer) tick


@dataclass
class CoreConfig:
    """rate [Hz]; limits: safety limits in periods."""

    rate: float = 500.0
    limits: SafetyLimits = field(default_factory=SafetyLimits)


class LoopCore:
    """Deterministic controller core (module doc). ``profile`` is a sequence of post setpoint
    rows (4 values [m], one per sample); ``controls`` one CornerControl per corner, or None
    for a corner the plant does not drive (it gets ``idle_current`` [A] while running), or
    one VehicleControl for the whole car."""

    def __init__(self, profile: Sequence[Sequence[float]], controls: Sequence[CornerControl | None] | VehicleControl,
                 config: CoreConfig | None = None, idle_current: float = 0.0) -> None:
        self.config = config or CoreConfig()
        self.vehicle: VehicleControl | None = controls if hasattr(controls, "step_all") else None  # type: ignore[assignment]
        if len(controls) != len(CORNERS):
            raise ValueError(f"need {len(CORNERS)} corner controls, got {len(controls)}")
        if len(profile) == 0:
            raise ValueError("empty drive profile")
        self.profile = [tuple(float(v) for v in row) for row in profile]
        self.controls = list(controls)
        self.idle_current = float(idle_current)
        self.period = 1.0 / self.config.rate
        self.safety = Safety(self.config.limits, self.period)
        self.assembler = SampleAssembler()
        self.step_index = -1
        self.done = False
        self.last_drive: tuple[float, ...] = self.profile[0]
        self.drive_at_trip: tuple[float, ...] | None = None
        self.last_sample: Sample | None = None
        self.status: dict[str, dict] = {}
        self.samples = 0
        self.missed = 0

    # -- inputs ------------------------------------------------------------------------------
    def on_frame(self, frame: Frame, t: float) -> Sample | None:
        """A decoded frame (rig.wire.codec.Frame) at loop time t [s]. Status frames go to safety;
        DAQ frames to the assembler, which returns a Sample when one is complete."""
        name = frame.name
        if name == "DRV_STATUS":
            self.status[name] = frame.values
            self.safety.on_drv_status(frame.values)
            return None
        if name == "SHAKER_STATUS":
            self.status[name] = frame.values
            self.safety.on_shaker_status(frame.values)
            return None
        if name == "DRV_LATCH":
            self.status[name] = frame.values
            self.safety.on_drv_latch(frame.values)
            return None
        return self.assembler.add(frame, t)

    def flush_sample(self, t: float) -> Sample | None:
        """The wait for a sample's last frame timed out: close it incomplete."""
        return self.assembler.flush(t)

    def on_sample(self, sample: Sample) -> Command:
        """Compute the command answering ``sample``."""
        self.samples += 1
        self.last_sample = sample
        safety = self.safety
        safety.on_sample(sample)
        self._advance_mode()
        mode = safety.mode
        if mode == Mode.RUN:
            self.step_index += 1
            if self.step_index >= len(self.profile):
                self.done = True
                safety.set_mode(Mode.IDLE, "completed")
                mode = Mode.IDLE
                return self._passive_command(sample, mode)
            drive = self.profile[self.step_index]
            if self.vehicle is not None:
                car_currents, car_forces, car_estimates = self.vehicle.step_all([sample.corner(c) for c in CORNERS])
                self.last_drive = drive
                return Command(mode, drive, tuple(car_currents), sample.counter, sample.index,
                               self.step_index, tuple(car_forces), tuple(car_estimates))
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
            self.last_drive = drive
            return Command(mode, drive, tuple(currents), sample.counter, sample.index,
                           self.step_index, tuple(forces), tuple(estimates))
        return self._passive_command(sample, mode)

    def on_missed(self) -> Command:
        """A loop period passed with no sample: count it and hold/ramp the outputs."""
        self.missed += 1
        self.safety.on_missed()
        self._advance_mode()
        sample = self.last_sample
        mode = self.safety.mode
        cmd = self._outputs(mode, None)
        return Command(mode, cmd[0], cmd[1], sample.counter if sample else 0,
                       sample.index if sample else -1, -1, from_sample=False)

    def stop(self, reason: str, message: str) -> None:
        """Orderly stop (Ctrl-C, SIGTERM): SAFE with the drive ramped down."""
        if self.safety.mode == Mode.IDLE:
            self.safety.stop(reason, message)
            self.done = True
            return
        self.safety.stop(reason, message)

    def fail(self, reason: str, message: str, mode: Mode = Mode.SAFE) -> None:
        """A fault found outside the core (plant process gone, bus error)."""
        self.safety.fail(reason, message, mode)

    @property
    def finished(self) -> bool:
        """The run is over: profile played, or a trip's ramp-down has ended."""
        return self.done or self.safety.ramp_done

    # -- internals ---------------------------------------------------------------------------
    def _advance_mode(self) -> None:
        safety = self.safety
        if safety.tripped:
            return
        if safety.mode == Mode.IDLE and self.last_sample is not None and safety.ready_to_arm():
            safety.set_mode(Mode.ARMED, "nodes seen")
        elif safety.mode == Mode.ARMED and safety.periods_in_mode >= self.config.limits.arm_periods:
            safety.set_mode(Mode.RUN, "armed")

    def _outputs(self, mode: Mode, sample: Sample | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(drive, currents) of a tick the law does not compute."""
        fs = self.config.limits.failsafe_current
        currents = (fs, fs, fs, fs)
        if mode in (Mode.SAFE, Mode.ESTOP):
            if self.drive_at_trip is None:
                self.drive_at_trip = self.last_drive  # ramp from the last setpoint sent
            k = ramp_factor(self.safety.periods_in_mode, self.config.limits.ramp_periods)
            drive = tuple(v * k for v in self.drive_at_trip)
        elif mode == Mode.IDLE and self.done:
            drive = (0.0, 0.0, 0.0, 0.0)
        else:
            drive = self.profile[0] if self.step_index < 0 else self.last_drive
        return drive, currents

    def _passive_command(self, sample: Sample, mode: Mode) -> Command:
        drive, currents = self._outputs(mode, sample)
        if self.vehicle is not None:
            estimates = tuple(self.vehicle.passive_all([sample.corner(c) for c in CORNERS], currents))
            return Command(mode, drive, currents, sample.counter, sample.index, -1, (), estimates)
        estimates = tuple(() if control is None else control.passive(sample.corner(corner), currents[i])
                          for i, (corner, control) in enumerate(zip(CORNERS, self.controls)))
        return Command(mode, drive, currents, sample.counter, sample.index, -1, (), estimates)
