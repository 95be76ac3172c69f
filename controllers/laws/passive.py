"""Passive damper: a constant coil current (the baseline of Tables 4.6-4.9).

u = F_MR(I0) sgn(v) (eq. 4.32), I0 = ``current_a`` (default: the driver's minimum, i_min).
"""
from __future__ import annotations

from collections.abc import Sequence

from controllers.laws.base import ControlLaw, Measurement


class PassiveLaw(ControlLaw):
    """Constant current I0 [A] (``current_a``, default i_min), whatever the state."""

    name = "passive"

    def __init__(self, current_a: float | None = None, **common) -> None:
        super().__init__(**common)
        d = self.damper
        i0 = d.i_min if current_a is None else current_a
        try:
            i0 = float(i0)
        except (TypeError, ValueError):
            raise ValueError(f"passive current_a must be a number, got {current_a!r}") from None
        if not d.i_min <= i0 <= d.i_max:
            raise ValueError(f"passive current_a must lie in [{d.i_min}, {d.i_max}] A, got {current_a!r}")
        self.current_a = i0
        self._force = float(d.coulomb_force(i0))

    def _wanted(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        v = estimate[3]
        return self._force if v > 0.0 else (-self._force if v < 0.0 else 0.0)

    def current(self, u: float, rel_velocity: float) -> float:
        """Always the constant current [A]."""
        return self.current_a

    def describe(self) -> dict:
        return {**super().describe(), "current_a": self.current_a}
