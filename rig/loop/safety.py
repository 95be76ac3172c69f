"""Safety and mode state machine of the loop: IDLE -> ARMED -> RUN -> (IDLE | SAFE | ESTOP), plus
the checks that trip it; every mode change is made here (rig.loop.core only asks). Pure logic, no clock, no bus: the loop feeds it samples, status frames and
missed-sample ticks, all counted in loop periods, so a replay trips it the same way.

- sensor timeout: ``sensor_timeout`` consecutive periods with no DAQ sample -> SAFE;
- feedback beyond its limits (body acceleration, suspension deflection, post displacement)
  -> ESTOP;
- lost damper driver (no DRV_STATUS for ``status_timeout`` periods, or its FAULT flag), a
  latched driver (DRV_LATCH LATCHED) and an interlocked shaker (SHAKER_STATUS STATE =
  INTERLOCK) -> SAFE; a latch already there before the run (IDLE) ends it at once with
  reason ``latched``: only a person clears it (`rig reset`, docs/safety.md), never a run;
- a bus-integrity fault (a second sender of a contract frame, rig.loop.shell) -> SAFE.
Every trip is kept in ``trips`` (the loop logs each as a /rig/event record).
In SAFE and ESTOP the damper gets the fail-safe current and the drive is ramped to neutral
over ``ramp_periods``; the run then ends with the reason and a one-line message.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from controllers.checks import Rule, checked
from rig import CORNERS


class Mode(IntEnum):
    """RIG_HEARTBEAT MODE values (dbc/rig.dbc VAL_ 128)."""

    IDLE = 0
    ARMED = 1
    RUN = 2
    SAFE = 3
    ESTOP = 4


SHAKER_INTERLOCK = 3
SHAKER_CAUSES = {0: "none", 1: "setpoint beyond stroke", 2: "feedback beyond limit", 3: "e-stop",
                 4: "drive timeout"}
DRV_LATCH_CAUSES = {0: "none", 1: "e-stop", 2: "driver fault"}
RESET_HINT = "only a person clears it: rig reset --bus SPEC (docs/safety.md)"


@dataclass(frozen=True)
@checked(Rule(lambda value: value >= 1, "safety limit {name} must be >= 1",
              ("sensor_timeout", "status_timeout", "ramp_periods")))
class SafetyLimits:
    """Limits and timeouts. Periods are loop periods (2 ms at 500 Hz).

    sensor_timeout: missed DAQ samples in a row before SAFE; status_timeout: periods without a
    DRV_STATUS (or SHAKER_STATUS) before the node counts as lost; arm_periods: periods in
    ARMED (nodes seen, drive at neutral) before RUN; ramp_periods: SAFE/ESTOP ramp-down of
    the drive; body_accel_max [m/s^2], deflection_max [m], post_disp_max [m]: feedback limits
    (ESTOP when exceeded at any corner); failsafe_current [A]: damper current in SAFE/ESTOP.
    """

    sensor_timeout: int = 10
    status_timeout: int = 50
    arm_periods: int = 10
    ramp_periods: int = 250
    body_accel_max: float = 50.0
    deflection_max: float = 0.15
    post_disp_max: float = 0.15
    failsafe_current: float = 0.5


@dataclass
class Trip:
    """Why the run left RUN: ``reason`` is a short key (JSON exit reason), ``message`` the
    one-line text for the engineer, ``mode`` SAFE or ESTOP."""

    mode: Mode
    reason: str
    message: str


class Safety:
    """The state machine. Call :meth:`on_sample`, :meth:`on_missed`, :meth:`on_drv_status`,
    :meth:`on_shaker_status` as things happen; read :attr:`mode` and :attr:`trip`."""

    def __init__(self, limits: SafetyLimits | None = None, period: float = 0.002,
                 corners: tuple[str, ...] = CORNERS) -> None:
        self.limits = limits or SafetyLimits()
        self.period = period
        self.corners = corners
        self.mode = Mode.IDLE
        self.trip: Trip | None = None
        self.missed_in_row = 0
        self.periods = 0
        self.since_drv: int | None = None  # periods since the last DRV_STATUS (None: never seen)
        self.since_shaker: int | None = None
        self.periods_in_mode = 0
        self.transitions: list[tuple[int, Mode, str]] = []
        self.trips: list[Trip] = []
        """Every trip in order (the first is ``trip``'s, unless a later one replaced it)."""

    # -- inputs -------------------------------------------------------------------------------
    def on_sample(self, sample) -> None:
        """A DAQ sample arrived (rig.loop.sample.Sample): reset the sensor timeout, check feedback."""
        self.missed_in_row = 0
        self._tick()
        if self.mode in (Mode.SAFE, Mode.ESTOP):
            return
        lim = self.limits
        v = sample.values
        for corner in self.corners:
            for key, limit, label, unit, scale in (
                ("BODY_ACCEL", lim.body_accel_max, "body acceleration", "m/s^2", 1.0),
                ("DEFLECTION", lim.deflection_max, "suspension deflection", "mm", 1e3),
                ("POST_DISP", lim.post_disp_max, "post displacement", "mm", 1e3),
            ):
                value = v.get(f"{key}_{corner}", 0.0)
                if abs(value) > limit:
                    self._trip(Mode.ESTOP, "feedback_limit",
                               f"{label} {value * scale:.1f} {unit} at {corner} beyond the limit "
                               f"{limit * scale:.1f} {unit} (sample {sample.index})")
                    return

    def on_missed(self) -> None:
        """One loop period passed without a DAQ sample."""
        self.missed_in_row += 1
        self._tick()
        if self.mode in (Mode.SAFE, Mode.ESTOP):
            return
        n = self.missed_in_row
        if n >= self.limits.sensor_timeout and self.mode != Mode.IDLE:
            self._trip(Mode.SAFE, "sensor_timeout",
                       f"lost plant/DAQ: no sensor sample for {n} periods "
                       f"({n * self.period * 1e3:.0f} ms, timeout {self.limits.sensor_timeout})")

    def on_drv_status(self, values: dict[str, float]) -> None:
        """A valid DRV_STATUS: the driver is alive; its FAULT flag trips SAFE."""
        self.since_drv = 0
        if values.get("FAULT", 0) and self.mode in (Mode.ARMED, Mode.RUN):
            self._trip(Mode.SAFE, "driver_fault", "damper driver reports FAULT (DRV_STATUS)")

    def on_shaker_status(self, values: dict[str, float]) -> None:
        """A valid SHAKER_STATUS: INTERLOCK while armed or running trips SAFE; an INTERLOCK
        latched before the run (IDLE) ends it (reason ``latched``)."""
        self.since_shaker = 0
        if int(values.get("STATE", 0)) == SHAKER_INTERLOCK:
            cause = SHAKER_CAUSES.get(int(values.get("CAUSE", 0)), "unknown")
            if self.mode in (Mode.ARMED, Mode.RUN):
                self._trip(Mode.SAFE, "shaker_interlock", f"shaker interlocked (cause: {cause}); {RESET_HINT}")
            elif self.mode == Mode.IDLE:
                self._trip(Mode.SAFE, "latched", f"shaker INTERLOCK latched before the run (cause: {cause}); "
                           f"{RESET_HINT}")

    def on_drv_latch(self, values: dict[str, float]) -> None:
        """A valid DRV_LATCH: a latched driver (fail-safe current) trips SAFE while armed or
        running, and ends a run that finds it latched (IDLE, reason ``latched``)."""
        if not int(values.get("LATCHED", 0)):
            return
        cause = DRV_LATCH_CAUSES.get(int(values.get("CAUSE", 0)), "unknown")
        if self.mode in (Mode.ARMED, Mode.RUN):
            self._trip(Mode.SAFE, "driver_latched", f"damper driver latched at fail-safe current (cause: {cause}); "
                       f"{RESET_HINT}")
        elif self.mode == Mode.IDLE:
            self._trip(Mode.SAFE, "latched", f"damper driver latched before the run (cause: {cause}); {RESET_HINT}")

    # -- the mode sequence (every mode change is made here) ------------------------------------
    def advance(self, sample_seen: bool) -> None:
        """IDLE -> ARMED once a sample and both status frames have been seen; ARMED -> RUN
        after ``arm_periods`` in ARMED. Nothing once tripped."""
        if self.tripped:
            return
        if self.mode == Mode.IDLE and sample_seen and self.since_drv is not None and self.since_shaker is not None:
            self.set_mode(Mode.ARMED, "nodes seen")
        elif self.mode == Mode.ARMED and self.periods_in_mode >= self.limits.arm_periods:
            self.set_mode(Mode.RUN, "armed")

    def complete(self) -> None:
        """The profile has played: RUN -> IDLE (reason ``completed``)."""
        self.set_mode(Mode.IDLE, "completed")

    def set_mode(self, mode: Mode, why: str = "") -> None:
        if mode != self.mode:
            self.mode = mode
            self.periods_in_mode = 0
            self.transitions.append((self.periods, mode, why))

    def stop(self, reason: str, message: str) -> None:
        """Orderly stop requested (Ctrl-C, SIGTERM): SAFE with ramp-down."""
        if self.mode not in (Mode.SAFE, Mode.ESTOP):
            self._trip(Mode.SAFE, reason, message)

    def fail(self, reason: str, message: str, mode: Mode = Mode.SAFE) -> None:
        """Trip from outside (e.g. the plant process exited)."""
        if self.mode not in (Mode.SAFE, Mode.ESTOP):
            self._trip(mode, reason, message)

    @property
    def tripped(self) -> bool:
        return self.mode in (Mode.SAFE, Mode.ESTOP)

    @property
    def ramp_done(self) -> bool:
        """True once the SAFE/ESTOP ramp-down has had its periods."""
        return self.tripped and self.periods_in_mode >= self.limits.ramp_periods

    # -- internals -----------------------------------------------------------------------------
    def _tick(self) -> None:
        self.periods += 1
        self.periods_in_mode += 1
        if self.since_drv is not None:
            self.since_drv += 1
        if self.since_shaker is not None:
            self.since_shaker += 1
        if self.mode in (Mode.ARMED, Mode.RUN):
            lim = self.limits.status_timeout
            if self.since_drv is not None and self.since_drv > lim:
                self._trip(Mode.SAFE, "lost_driver",
                           f"lost damper driver: no DRV_STATUS for {self.since_drv} periods "
                           f"({self.since_drv * self.period * 1e3:.0f} ms)")
            elif self.since_shaker is not None and self.since_shaker > lim:
                self._trip(Mode.SAFE, "lost_shaker",
                           f"lost shaker: no SHAKER_STATUS for {self.since_shaker} periods "
                           f"({self.since_shaker * self.period * 1e3:.0f} ms)")

    def _trip(self, mode: Mode, reason: str, message: str) -> None:
        self.trip = Trip(mode, reason, message)
        self.trips.append(self.trip)
        self.set_mode(mode, reason)


def ramp_factor(periods_in_mode: int, ramp_periods: int) -> float:
    """Linear ramp 1 -> 0 over ramp_periods (drive scale in SAFE/ESTOP)."""
    if periods_in_mode >= ramp_periods:
        return 0.0
    return 1.0 - periods_in_mode / ramp_periods
