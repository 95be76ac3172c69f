"""Discrete model of the driver/coil lag (Table 4.4) for the controller side: a dead time
then a first-order lag, rise and fall apart, in whole samples of dt.

Each change of the command takes effect after the dead time of its own direction (a change
"rises" when it grows in magnitude or flips sign), and the output then follows the target
with the time constant of the direction it moves in. Used for the loop's belief of the coil
current (rig.loop.control) and for the lagged damper level of the in-process simulation
(controllers.sim). The plant has its own, exact-in-time model (rig.plant.lag).
"""
from __future__ import annotations

import math

from controllers.params import LagParams


def _rises(new: float, old: float) -> bool:
    return abs(new) > abs(old) or new * old < 0.0


class LagLine:
    """lag: LagParams, or a float pure dead time [s]; dt [s] the step; y0 the initial value.

    ``push(command)`` records the command of this step, ``step()`` advances one step and
    returns the output; ``__call__(command)`` does both.
    """

    def __init__(self, lag: LagParams | float, dt: float, y0: float = 0.0):
        if isinstance(lag, LagParams):
            self.lag = lag
            self.n_rise = max(int(round(lag.dead_time_rise / dt)), 0)
            self.n_fall = max(int(round(lag.dead_time_fall / dt)), 0)
            self.a_rise = 1.0 - math.exp(-dt / lag.time_constant_rise) if lag.time_constant_rise > 0 else 1.0
            self.a_fall = 1.0 - math.exp(-dt / lag.time_constant_fall) if lag.time_constant_fall > 0 else 1.0
        else:
            tau = float(lag)
            if not (math.isfinite(tau) and tau >= 0):
                raise ValueError(f"lag must be >= 0 s, got {lag!r}")
            self.lag = LagParams(tau, 0.0, tau, 0.0)
            self.n_rise = self.n_fall = int(round(tau / dt))
            self.a_rise = self.a_fall = 1.0
        # the shorter dead time belongs to the later change: apply it last
        self._order = sorted(((self.n_rise, True), (self.n_fall, False)), reverse=True)
        self.reset(y0)

    def reset(self, value: float) -> None:
        """Settled at ``value``: every past command equal to it."""
        self.hist = [value] * (max(self.n_rise, self.n_fall) + 2)
        self.pos = 0
        self.target = value
        self.y = value

    def push(self, command: float) -> None:
        self.pos = (self.pos + 1) % len(self.hist)
        self.hist[self.pos] = command

    def step(self) -> float:
        hist, n, pos = self.hist, len(self.hist), self.pos
        for delay, rising in self._order:
            value, before = hist[(pos - delay) % n], hist[(pos - delay - 1) % n]
            if value != before and _rises(value, before) == rising:
                self.target = value
        y, target = self.y, self.target
        if target != y:
            y += (target - y) * (self.a_rise if _rises(target, y) else self.a_fall)
        self.y = y
        return y

    def __call__(self, command: float) -> float:
        self.push(command)
        return self.step()
