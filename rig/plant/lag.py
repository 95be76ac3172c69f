"""Coil-current response of the damper driver: a pure delay, then a first-order lag, with
separate values for rising and falling current (seed 4.4.2.1, Table 4.4).

Model (exact, not discretised): with c(t) the commanded current (piecewise constant, a change
takes effect at the time it is given to `command`), let r(t) = c(t - Td_rise) and
f(t) = c(t - Td_fall). The coil current i(t) obeys

    di/dt = (r - i) / T_rise   while r > i          (rising)
    di/dt = (f - i) / T_fall   while f < i          (falling)
    di/dt = 0                  otherwise            (between the two delayed targets)

so a step 0 -> I reaches 63 % of I after Td_rise + T_rise, a step I -> 0 after
Td_fall + T_fall. Between breakpoints (change times + dead times) the targets are constant
and i moves monotonically toward its target, so `advance` integrates each piece exactly.
A time constant of 0 means an instantaneous response after the dead time.
"""
from __future__ import annotations

import math
from collections import deque

from controllers.params import LagParams


class CoilLag:
    """One coil channel. Times in s (the plant's simulated time), currents in A."""

    __slots__ = ("td_r", "tau_r", "td_f", "tau_f", "i", "t", "_hist", "_pending", "_keep")

    def __init__(self, lag: LagParams, current: float = 0.0, t: float = 0.0):
        self.td_r = lag.dead_time_rise
        self.tau_r = lag.time_constant_rise
        self.td_f = lag.dead_time_fall
        self.tau_f = lag.time_constant_fall
        self.i = float(current)
        self.t = float(t)
        # command history: (time the change takes effect, value); first entry from -inf
        self._hist: deque[tuple[float, float]] = deque([(-math.inf, float(current))])
        self._pending = False  # a change still inside its dead time window, or i not settled
        self._keep = max(self.td_r, self.td_f)

    def command(self, t: float, value: float) -> None:
        """The driver's current setpoint becomes `value` [A] from time `t` [s] on."""
        if value != self._hist[-1][1]:
            self._hist.append((t, value))
            self._pending = True

    def _cmd_at(self, tau: float) -> float:
        hist = self._hist
        for k in range(len(hist) - 1, -1, -1):
            if hist[k][0] <= tau:
                return hist[k][1]
        return hist[0][1]

    def advance(self, t1: float) -> float:
        """Integrate exactly from the last time to `t1`; return the current i(t1) [A]."""
        t0 = self.t
        if t1 <= t0:
            return self.i
        self.t = t1
        if not self._pending:
            return self.i
        hist = self._hist
        # drop history no delayed target can reach any more (keep the one in force)
        horizon = t0 - self._keep
        while len(hist) > 1 and hist[1][0] <= horizon:
            hist.popleft()
        cuts = [t0]
        for tc, _ in hist:
            for tb in (tc + self.td_r, tc + self.td_f):
                if t0 < tb < t1:
                    cuts.append(tb)
        cuts.sort()
        cuts.append(t1)
        i = self.i
        for k in range(len(cuts) - 1):
            ta, tb = cuts[k], cuts[k + 1]
            if tb <= ta:
                continue
            mid = 0.5 * (ta + tb)
            r = self._cmd_at(mid - self.td_r)
            f = self._cmd_at(mid - self.td_f)
            if r > i:
                i = r if self.tau_r <= 0.0 else r + (i - r) * math.exp(-(tb - ta) / self.tau_r)
            elif f < i:
                i = f if self.tau_f <= 0.0 else f + (i - f) * math.exp(-(tb - ta) / self.tau_f)
        self.i = i
        # settled: no change within its dead time window and i at the command
        last_t, last_v = hist[-1]
        if t1 - last_t > self._keep and abs(i - last_v) < 1e-9:
            self.i = last_v
            self._pending = False
        return self.i
