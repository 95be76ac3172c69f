"""Coil-current response of the damper driver: a pure delay, then a first-order lag, with
separate values for rising and falling current (section 4.4.2.1, Table 4.4).

Model (exact, not discretised): the commanded current c(t) is piecewise constant. Each
change k (time t_k, value c_k) reaches the coil's target after its own dead time:
Td_rise if c_k is above the value before it, Td_fall if below. The target e(t) is the value
of the change that took effect last (largest t_k + Td_k <= t). The coil current obeys

    di/dt = (e - i) / T_rise   while e > i          (rising)
    di/dt = (e - i) / T_fall   while e < i          (falling)

so a step 0 -> I reaches 63 % of I after Td_rise + T_rise, a step I -> 0 after
Td_fall + T_fall, whichever dead time is the longer. Between breakpoints (the changes'
effect times) the target is constant and i moves monotonically toward it, so `advance`
integrates each piece exactly. A time constant of 0 means an instantaneous response after
the dead time. Pending changes are kept sorted by effect time (ties: the later command
wins), so advancing pops them in order: O(1) per change in the usual case.
"""
from __future__ import annotations

import math
from bisect import bisect_right

from controllers.params import LagParams


class CoilLag:
    """One coil channel. Times in s (the plant's simulated time), currents in A."""

    __slots__ = ("_eff", "_last", "_pend", "_pending", "i", "t", "target", "tau_f", "tau_r", "td_f", "td_r")

    def __init__(self, lag: LagParams, current: float = 0.0, t: float = 0.0):
        self.td_r = lag.dead_time_rise
        self.tau_r = lag.time_constant_rise
        self.td_f = lag.dead_time_fall
        self.tau_f = lag.time_constant_fall
        self.i = float(current)
        self.t = float(t)
        self.target = float(current)  # the change in effect now
        self._pend: list[tuple[float, float]] = []  # (effect time, value), sorted by effect time
        self._eff: list[float] = []  # the effect times alone (for bisect)
        self._last = float(current)  # last commanded value (direction of the next change)
        self._pending = False  # a change not yet in effect, or i not settled

    def command(self, t: float, value: float) -> None:
        """The driver's current setpoint becomes `value` [A] from time `t` [s] on."""
        last = self._last
        if value != last:
            eff = t + (self.td_r if value > last else self.td_f)
            effs = self._eff
            if not effs or eff >= effs[-1]:
                effs.append(eff)
                self._pend.append((eff, value))
            else:  # a change with the shorter dead time overtakes pending ones
                k = bisect_right(effs, eff)
                effs.insert(k, eff)
                self._pend.insert(k, (eff, value))
            self._last = value
            self._pending = True

    def _segment(self, i: float, e: float, dt: float) -> float:
        if e > i:
            return e if self.tau_r <= 0.0 else e + (i - e) * math.exp(-dt / self.tau_r)
        if e < i:
            return e if self.tau_f <= 0.0 else e + (i - e) * math.exp(-dt / self.tau_f)
        return i

    def advance(self, t1: float) -> float:
        """Integrate exactly from the last time to `t1`; return the current i(t1) [A]."""
        ta = self.t
        if t1 <= ta:
            return self.i
        self.t = t1
        if not self._pending:
            return self.i
        i, e = self.i, self.target
        pend, effs = self._pend, self._eff
        n = 0
        while n < len(pend) and pend[n][0] <= t1:
            tb, value = pend[n]
            if tb > ta:
                i = self._segment(i, e, tb - ta)
                ta = tb
            e = value
            n += 1
        if n:
            del pend[:n]
            del effs[:n]
        i = self._segment(i, e, t1 - ta)
        self.target = e
        if not pend and abs(i - e) < 1e-9:  # settled
            i = e
            self._pending = False
        self.i = i
        return i
