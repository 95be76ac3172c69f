"""Skyhook baselines (semi-active, Karnopp 1974).

- ``skyhook_onoff``: the maximum current ``i_on`` (default i_max) when x2' (x2' - x1') > 0,
  the minimum otherwise: u = F_MR(I) sgn(v) (eq. 4.32).
- ``skyhook`` (continuous): the total damper force cs v + u follows the skyhook force
  c_sky x2', so u = c_sky x2' - cs v, clipped by the semi-active rules of the base class.
x2' and v = x2' - x1' come from the estimate x^ = [x2, x2-x1, x2', x2'-x1'].
"""
from __future__ import annotations

from collections.abc import Sequence

from controllers.laws.base import ControlLaw, Measurement, check_positive


class SkyhookOnOffLaw(ControlLaw):
    """On-off skyhook: I = i_on if x2' v > 0 else i_min."""

    name = "skyhook_onoff"

    def __init__(self, i_on: float | None = None, **common) -> None:
        super().__init__(**common)
        d = self.damper
        i_on = d.i_max if i_on is None else check_positive("skyhook i_on", i_on)
        if not d.i_min <= i_on <= d.i_max:
            raise ValueError(f"skyhook i_on must lie in [{d.i_min}, {d.i_max}] A, got {i_on!r}")
        self.i_on = i_on
        self._f_on = float(d.coulomb_force(i_on))
        self._on = False

    def _reset(self) -> None:
        self._on = False

    def _wanted(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        v = estimate[3]
        self._on = on = estimate[2] * v > 0.0
        f = self._f_on if on else self._f_min
        return f if v > 0.0 else (-f if v < 0.0 else 0.0)

    def describe(self) -> dict:
        return {**super().describe(), "i_on_a": self.i_on}


class SkyhookLaw(ControlLaw):
    """Continuous skyhook: u = c_sky x2' - cs v [N], c_sky [N s/m] (default 3000)."""

    name = "skyhook"

    def __init__(self, c_sky: float = 3000.0, **common) -> None:
        super().__init__(**common)
        self.c_sky = check_positive("skyhook c_sky", c_sky)
        self._cs = float(self.damper.cs)

    def _wanted(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        return self.c_sky * estimate[2] - self._cs * estimate[3]

    def describe(self) -> dict:
        return {**super().describe(), "c_sky_ns_per_m": self.c_sky}
