"""Coil-current response of the damper driver: a pure delay, then a first-order lag, with
separate values for rising and falling current (seed 4.4.2.1, Table 4.4).

Model (exact, not discretised): the commanded current c(t) is piecewise constant. Each
change k (time t_k, value c_k) reaches the coil's target after its own dead time:
Td_rise if c_k is above the value before it, Td_fall if below. The target e(t) is the value
of the change that took effect last (largest t_k + Td_k <= t). The coil current obeys

    di/dt = (e - i) / T_rise   while e > i          (rising)
    di/dt = (e - i) / T_fall   while e < i          (falling)

so a step 0 -> I reaches 63 % of I after Td_rise + T_rise, a step I -> 0 after
Td_fall + T_fall, whichever dead time is the longer. Between breakpoints (change times + dead times) the targets are constant
and i moves monotonically toward its target, so `advance` integrates each piece exactly.
A time constant of 0 means an instantaneous response after the dead time.
"""
from __future__ import annotations

import math
from collections import deque

from controllers.params import LagParams


class CoilLag:
    """One coil channel. Times in s (the plant's simulated time), currents in A."""

    __slots__ = ("td_r", "tau_r", "td_f", "tau_f", "i", "t", "_hist", "_pending", "_last")

    def __init__(self, lag: LagParams, current: float = 0.0, t: float = 0.0):
        self.td_r = lag.dead_time_rise
        self.tau_r = lag.time_constant_rise
        self.td_f = lag.dead_time_fall
        self.tau_f = lag.time_constant_fall
        self.i = float(current)
        self.t = float(t)
        # pending changes: (time the change takes effect = t_k + its dead time, value); the
        # first entry is the target in force since before the last `advance` (from -inf)
        self._hist: deque[tuple[float, float]] = deque([(-math.inf, float(current))])
        self._last = float(current)  # last commanded value (direction of the next change)
        self._pending = False  # a change not yet in effect, or i not settled

    def command(self, t: float, value: float) -> None:
        """The driver's current setpoint becomes `value` [A] from time `t` [s] on."""
        last = self._last
        if value != last:
            self._hist.append((t + (self.td_r if value > last else self.td_f), value))
            self._last = value
            self._pending = True

    def _target_at(self, tau: float) -> float:
        """Value of the command change that took effect last at time tau (module docstring)."""
        best_time, best = -math.inf, self._hist[0][1]
        for effect, value in self._hist:
            if best_time <= effect <= tau:
                best_time, best = effect, value
        return best

    def advance(self, t1: float) -> float:
        """Integrate exactly from the last time to `t1`; return the current i(t1) [A]."""
        t0 = self.t
        if t1 <= t0:
            return self.i
        self.t = t1
        if not self._pending:
            return self.i
        hist = self._hist
        # changes in effect by t0 can only lose to the one in force at t0: fold them into it
        if len(hist) > 1 and hist[1][0] <= t0:
            now = self._target_at(t0)
            hist = self._hist = deque([(-math.inf, now)] + [h for h in hist if h[0] > t0])
        cuts = sorted(e for e, _ in hist if t0 < e < t1)
        cuts.insert(0, t0)
        cuts.append(t1)
        i = self.i
        for k in range(len(cuts) - 1):
            ta, tb = cuts[k], cuts[k + 1]
            if tb <= ta:
                continue
            e = self._target_at(0.5 * (ta + tb)) if len(hist) > 1 else hist[0][1]
            if e > i:
                i = e if self.tau_r <= 0.0 else e + (i - e) * math.exp(-(tb - ta) / self.tau_r)
            elif e < i:
                i = e if self.tau_f <= 0.0 else e + (i - e) * math.exp(-(tb - ta) / self.tau_f)
        self.i = i
        # settled: every change in effect and i at the target
        if all(e <= t1 for e, _ in hist):
            target = self._target_at(t1)
            if abs(i - target) < 1e-9:
                self.i = target
                self._hist = deque([(-math.inf, target)])
                self._pending = False
        return self.i
