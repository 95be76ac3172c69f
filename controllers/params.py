"""Physical parameter sets shared by the controllers and (as data only) by the plant.

Units are SI throughout: N/m, N s/m, kg, A, s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class QuarterCarParams:
    """Quarter car of eq. 4.33, Table 4.5.

    ks: suspension stiffness [N/m]; kt: tyre stiffness [N/m];
    m2: sprung (body) mass [kg]; m1: unsprung (wheel) mass [kg].
    The damper (viscous cs and controllable Coulomb force) lives in BinghamParams.
    """

    ks: float = 20_000.0
    kt: float = 180_000.0
    m2: float = 320.0
    m1: float = 40.0


@dataclass(frozen=True)
class BinghamParams:
    """Bingham MR damper, eq. 4.32: F = cs*v + (a1*I^2 + a2*I + a3)*sgn(v).

    cs [N s/m], a1 [N/A^2], a2 [N/A], a3 [N]; coil current range [i_min, i_max] in A.
    """

    cs: float
    a1: float
    a2: float
    a3: float
    i_min: float = 0.0
    i_max: float = 2.0

    def __post_init__(self) -> None:
        """Refuse a damper that the inverse cannot serve (one-line ValueError).

        Checks: all values finite; cs >= 0; 0 <= i_min < i_max (a negative or inverted
        current range is refused); F_MR(i_min) >= 0; F_MR strictly increasing on
        [i_min, i_max] (dF_MR/dI = 2 a1 I + a2 > 0 at both ends, enough for a quadratic).
        """
        values = (self.cs, self.a1, self.a2, self.a3, self.i_min, self.i_max)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"Bingham parameters must be finite, got {values}")
        if self.cs < 0.0:
            raise ValueError(f"Bingham cs must be >= 0 N s/m, got {self.cs}")
        if self.i_min < 0.0 or self.i_max <= self.i_min:
            raise ValueError(
                f"Bingham current range must satisfy 0 <= i_min < i_max, got [{self.i_min}, {self.i_max}] A"
            )
        if self.coulomb_force(self.i_min) < 0.0:
            raise ValueError(f"Bingham F_MR(i_min) must be >= 0 N, got {self.coulomb_force(self.i_min)}")
        for current in (self.i_min, self.i_max):
            if 2.0 * self.a1 * current + self.a2 <= 0.0:
                raise ValueError(f"Bingham F_MR must increase with current on [i_min, i_max]; dF/dI <= 0 at {current} A")

    def coulomb_force(self, current: float) -> float:
        """F_MR(I) = a1 I^2 + a2 I + a3 [N] (eq. 4.32)."""
        return self.a1 * current * current + self.a2 * current + self.a3


# Table 4.5. Controllable Coulomb force is only 315..493 N over 0..2 A next to 1317 N s/m viscous.
SEED_DAMPER = BinghamParams(cs=1317.0, a1=18.98, a2=51.22, a3=314.77)

# A realistic passenger-car MR damper (the default wherever control is demonstrated).
# Sources: LORD RD-8040-1 MR damper product bulletin (peak force > 2447 N at 1 A and 51 mm/s,
# < 667 N at 0 A and 203 mm/s; 2 A intermittent), and the Delphi MagneRide corner damper
# data summarised in Dixon, "The Shock Absorber Handbook", 2nd ed., ch. 11 (yield force
# ~0.1 kN off-state to several kN on-state, low off-state viscous damping).
# Fitted here as: F_MR(0 A) = 120 N, F_MR(1 A) = 1260 N, F_MR(2 A) = 3000 N; cs = 400 N s/m.
AUTOMOTIVE_DAMPER = BinghamParams(cs=400.0, a1=300.0, a2=840.0, a3=120.0)

DAMPER_PRESETS: dict[str, BinghamParams] = {
    "automotive": AUTOMOTIVE_DAMPER,
    "seed": SEED_DAMPER,
}
DEFAULT_DAMPER = "automotive"


@dataclass(frozen=True)
class LagParams:
    """Driver + coil chain: pure delay then first-order lag, separate for rising and falling
    current (Table 4.4: rising faster than falling). All in seconds.

    Default: 63 % of a current step reached after 8+13 = 21 ms rising, 10+16 = 26 ms falling.
    """

    dead_time_rise: float = 0.008
    time_constant_rise: float = 0.013
    dead_time_fall: float = 0.010
    time_constant_fall: float = 0.016

    @property
    def total_rise(self) -> float:
        """Dead time plus time constant for a rising step [s]."""
        return self.dead_time_rise + self.time_constant_rise

    @property
    def total_fall(self) -> float:
        """Dead time plus time constant for a falling step [s]."""
        return self.dead_time_fall + self.time_constant_fall


def damper_preset(name: str) -> BinghamParams:
    """Look up a damper preset by name; ValueError names the known presets."""
    try:
        return DAMPER_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown damper preset {name!r}; known: {', '.join(DAMPER_PRESETS)}") from None
