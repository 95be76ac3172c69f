"""Node logic the plant plays besides the physics: the damper driver and the shaker controller.

Pure state machines on the plant's simulated time t [s] (no clock reads, no bus), so the
same inputs give the same behaviour in real time and in lockstep.

Heartbeat MODE (RIG_HEARTBEAT): 0 IDLE, 1 ARMED, 2 RUN, 3 SAFE, 4 ESTOP.
Latches (docs/safety.md): an ESTOP heartbeat, from any sender and in any state, latches the
driver (fail-safe current) and the shaker (INTERLOCK), and so do the shaker's own interlocks
(setpoint beyond the stroke, feedback beyond its limit). A latch is cleared only by a
RIG_RESET frame that answers the latched node's challenge: on each latch the node draws a
new random nonzero CHALLENGE and publishes it in its status frame (DRV_LATCH,
SHAKER_STATUS); `rig reset` reads it and sends it back. No heartbeat mode clears a latch,
so neither a forged IDLE/ARMED pair nor a new run starting does. A wrong or stale answer
changes nothing (counted in ``bad_resets``). A shaker HOLD (drive timeout: the normal end of
a run too) is not a latch: it clears on any IDLE or ARMED heartbeat.
"""
from __future__ import annotations

import secrets
from collections.abc import Callable, Sequence

IDLE, ARMED, RUN, SAFE, ESTOP = range(5)
REARM_MODES = (IDLE, ARMED)

# SHAKER_STATUS.STATE / CAUSE (VAL_ tables of dbc/rig.dbc)
OFF, READY, RUNNING, INTERLOCK, HOLD = range(5)
STATE_NAMES = ("OFF", "READY", "RUNNING", "INTERLOCK", "HOLD")
NONE, SETPOINT_STROKE, FEEDBACK_LIMIT, CAUSE_ESTOP, DRIVE_TIMEOUT = range(5)
CAUSE_NAMES = ("NONE", "SETPOINT_STROKE", "FEEDBACK_LIMIT", "ESTOP", "DRIVE_TIMEOUT")
# DRV_LATCH.CAUSE
LATCH_NONE, LATCH_ESTOP, LATCH_FAULT = range(3)
LATCH_CAUSE_NAMES = ("NONE", "ESTOP", "FAULT")


def random_challenge() -> int:
    """A latch challenge: uniform over 1..65535 from the OS's random source (0 means
    "not latched" on the bus, so it is never drawn)."""
    return 1 + secrets.randbelow(0xFFFF)


def seeded_challenges(seed: int) -> Callable[[], int]:
    """Reproducible challenges (tests that compare two runs frame for frame)."""
    import random

    rng = random.Random(seed)
    return lambda: rng.randint(1, 0xFFFF)


class Driver:
    """4-channel MR coil-current driver.

    - Commands are clipped to [i_min, i_max] of the damper.
    - Watchdog: no valid RIG_DAMPER_CMD for more than `watchdog_s` -> fail-safe current,
      WATCHDOG = 1 and FAILSAFE = 1. It recovers by itself on the next valid command (a
      driver cannot know more; the controller decides whether to go on). At start-up the
      watchdog runs from t = 0, so a driver that never hears a command goes fail-safe.
    - E-stop: an ESTOP heartbeat -> fail-safe current (FAILSAFE = 1), latched (``latched``,
      DRV_LATCH) until a RIG_RESET answers ``challenge`` (module doc).
    """

    def __init__(self, n: int, watchdog_s: float, failsafe_a: float, i_min: float, i_max: float,
                 challenge: Callable[[], int] = random_challenge):
        self.n = n
        self.watchdog_s = watchdog_s
        self.failsafe_a = min(max(failsafe_a, i_min), i_max)
        self.i_min, self.i_max = i_min, i_max
        self.cmd = [0.0] * n
        self.last_cmd_t = 0.0
        self.latched = False
        self.cause = LATCH_NONE
        self.challenge = 0
        self._draw = challenge
        self.watchdog = False
        self.failsafe = False
        self.mode: int | None = None  # the last RIG_HEARTBEAT MODE (None: none yet)
        self.trips = 0
        self.latches = 0
        self.resets = 0
        self.bad_resets = 0

    @property
    def estop(self) -> bool:
        """True while latched at the fail-safe current."""
        return self.latched

    def on_command(self, t: float, currents: Sequence[float]) -> None:
        lo, hi = self.i_min, self.i_max
        self.cmd = [lo if c < lo else (hi if c > hi else c) for c in currents]
        self.last_cmd_t = t

    def on_heartbeat(self, t: float, mode: int) -> None:
        if mode == ESTOP and not self.latched:
            self.latched, self.cause, self.challenge = True, LATCH_ESTOP, self._draw()
            self.latches += 1
        self.mode = mode

    def on_reset(self, t: float, challenge: int) -> bool:
        """A RIG_RESET: clears the latch when ``challenge`` is the one published. Returns True
        when it cleared."""
        if not self.latched:
            return False
        if int(challenge) != self.challenge:
            self.bad_resets += 1
            return False
        self.latched, self.cause, self.challenge = False, LATCH_NONE, 0
        self.resets += 1
        return True

    def latch_values(self) -> list[int]:
        """DRV_LATCH values: LATCHED, CAUSE, CHALLENGE."""
        return [int(self.latched), self.cause, self.challenge]

    def update(self, t: float) -> list[float]:
        """Coil current setpoints from time t on [A] (command, or fail-safe)."""
        wd = (t - self.last_cmd_t) > self.watchdog_s + 1e-9
        if wd and not self.watchdog:
            self.trips += 1
        self.watchdog = wd
        self.failsafe = wd or self.estop
        if self.failsafe:
            return [self.failsafe_a] * self.n
        return self.cmd


class Shaker:
    """4-post shaker controller (also the damper tester's actuator controller on the bench).

    States (SHAKER_STATUS.STATE): OFF until the first frame from the controller; READY (posts
    at neutral) until a valid drive; RUNNING while valid drives arrive; HOLD (cause
    DRIVE_TIMEOUT) when no valid drive came for `drive_timeout_s` while RUNNING: the posts
    hold the last setpoint for `hold_s`, then ramp to neutral at `ramp_rate`; INTERLOCK on a
    setpoint beyond +-stroke (SETPOINT_STROKE), post feedback beyond +-feedback_limit
    (FEEDBACK_LIMIT) or an ESTOP heartbeat (ESTOP): the posts ramp to neutral. INTERLOCK
    latches until a RIG_RESET answers ``challenge`` (module doc), then READY; HOLD until the
    next IDLE or ARMED heartbeat. Drives are ignored in INTERLOCK and HOLD.
    """

    def __init__(self, n: int, stroke: float, feedback_limit: float, drive_timeout_s: float, hold_s: float,
                 ramp_rate: float, dt: float, challenge: Callable[[], int] = random_challenge):
        self.n = n
        self.stroke = stroke
        self.feedback_limit = feedback_limit
        self.drive_timeout_s = drive_timeout_s
        self.hold_s = hold_s
        self.ramp_step = ramp_rate * dt
        self.state = OFF
        self.cause = NONE
        self.target = [0.0] * n
        self.out = [0.0] * n
        self.last_drive_t = 0.0
        self.hold_t = 0.0
        self.mode: int | None = None  # the last RIG_HEARTBEAT MODE (None: none yet)
        self.trips: dict[str, int] = {}
        self.challenge = 0
        self._draw = challenge
        self.resets = 0
        self.bad_resets = 0

    def _latch(self, t: float, state: int, cause: int) -> None:
        if self.state in (INTERLOCK, HOLD) and not (state == INTERLOCK and self.state == HOLD):
            return  # keep the first cause (HOLD may still escalate to INTERLOCK)
        self.state, self.cause = state, cause
        self.hold_t = t
        if state == INTERLOCK:
            self.challenge = self._draw()
        name = CAUSE_NAMES[cause]
        self.trips[name] = self.trips.get(name, 0) + 1

    def on_heartbeat(self, t: float, mode: int) -> None:
        if mode == ESTOP:
            self._latch(t, INTERLOCK, CAUSE_ESTOP)
        elif mode in REARM_MODES and self.state == HOLD:
            self.state, self.cause = READY, NONE
            self.target = [0.0] * self.n
        elif self.state == OFF:
            self.state = READY
        self.mode = mode

    def on_reset(self, t: float, challenge: int) -> bool:
        """A RIG_RESET: clears INTERLOCK (to READY, posts ramping to neutral) when
        ``challenge`` is the one published. Returns True when it cleared."""
        if self.state != INTERLOCK:
            return False
        if int(challenge) != self.challenge:
            self.bad_resets += 1
            return False
        self.state, self.cause, self.challenge = READY, NONE, 0
        self.target = [0.0] * self.n
        self.resets += 1
        return True

    def status_values(self) -> list[int]:
        """SHAKER_STATUS values: STATE, CAUSE, CHALLENGE."""
        return [self.state, self.cause, self.challenge]

    def on_drive(self, t: float, setpoints: Sequence[float]) -> None:
        if self.state in (INTERLOCK, HOLD):
            return
        lim = self.stroke + 1e-9
        for s in setpoints:
            if s > lim or s < -lim:
                self._latch(t, INTERLOCK, SETPOINT_STROKE)
                return
        self.target = list(setpoints)
        self.state = RUNNING
        self.last_drive_t = t

    def update(self, t: float, feedback: Sequence[float]) -> list[float]:
        """Post setpoints from time t on [m], given the post feedback positions now."""
        lim = self.feedback_limit
        for x in feedback:
            if x > lim or x < -lim:
                self._latch(t, INTERLOCK, FEEDBACK_LIMIT)
                break
        st = self.state
        if st == RUNNING:
            if t - self.last_drive_t > self.drive_timeout_s + 1e-9:
                self._latch(t, HOLD, DRIVE_TIMEOUT)
            else:
                self.out = self.target
                return self.out
        st = self.state
        if st == HOLD and t - self.hold_t < self.hold_s:
            return self.out
        # READY / OFF / INTERLOCK / HOLD after hold_s: ramp toward neutral
        step = self.ramp_step
        out = self.out
        if any(out):
            self.out = out = [0.0 if -step <= o <= step else (o - step if o > 0 else o + step) for o in out]
        return out
