"""Physical parameter sets shared by the controllers and (as data only) by the plant.

Units are SI throughout: N/m, N s/m, kg, A, s.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from controllers.checks import Rule, checked, finite_nonnegative, finite_positive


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



def _car_rules(damping: tuple[str, ...]) -> tuple[Rule, Rule]:
    """Every field of a car finite and > 0 but the ``damping`` ones, finite and >= 0."""
    return (Rule(finite_positive, "{cls}.{name} must be finite and > 0, got {value!r}"),
            Rule(finite_nonnegative, "{cls}.{name} must be finite and >= 0, got {value!r}", damping))


@dataclass(frozen=True)
@checked(*_car_rules(damping=("csf", "csr")))
class HalfCarParams:
    """4-DOF half car (pitch plane) of eq. 4.1-4.3, Figure 4.1.

    The chapter's half-car section gives no numbers; the defaults are one side (half the body
    mass and pitch inertia, one front and one rear corner) of the Table 4.12 car.
    m2: body mass [kg]; i_pitch: pitch inertia Ic [kg m^2]; a, b: CG to front/rear axle [m];
    m1f, m1r: wheel masses [kg]; ksf, ksr: suspension stiffness [N/m]; csf, csr: viscous
    damping [N s/m]; ktf, ktr: tyre stiffness [N/m].
    """

    m2: float = 750.0
    i_pitch: float = 1080.0
    a: float = 1.4
    b: float = 1.7
    m1f: float = 59.0
    m1r: float = 59.0
    ksf: float = 35_000.0
    ksr: float = 38_000.0
    csf: float = 1000.0
    csr: float = 1100.0
    ktf: float = 190_000.0
    ktr: float = 190_000.0

    @property
    def distribution_coefficient(self) -> float:
        """epsilon = rho_y^2 / (a b) = Ic / (m2 a b) (eq. 4.2)."""
        return self.i_pitch / (self.m2 * self.a * self.b)

    def sprung_mass_split(self) -> tuple[float, float, float]:
        """(m2f, m2r, m2c) [kg] of eq. 4.2: the body as front, rear and centre point masses."""
        rho2 = self.i_pitch / self.m2
        wheelbase = self.a + self.b
        return (
            self.m2 * rho2 / (self.a * wheelbase),
            self.m2 * rho2 / (self.b * wheelbase),
            self.m2 * (1.0 - rho2 / (self.a * self.b)),
        )


@dataclass(frozen=True)
@checked(*_car_rules(damping=("cs_front", "cs_rear")))
class FullCarParams:
    """7-DOF full car of eq. 4.54-4.61, Table 4.12 (left/right symmetric).

    Corners A, B, C, D = FL, FR, RL, RR. m2: body mass [kg]; i_pitch, i_roll [kg m^2];
    a, b: CG to front/rear axle [m]; t: half track [m] (Table 4.12 prints 0.45 m);
    m1: each wheel mass [kg]; ks_front/ks_rear [N/m]; cs_front/cs_rear [N s/m]; kt [N/m].
    """

    m2: float = 1500.0
    i_pitch: float = 2160.0
    i_roll: float = 460.0
    a: float = 1.4
    b: float = 1.7
    t: float = 0.45
    m1: float = 59.0
    ks_front: float = 35_000.0
    ks_rear: float = 38_000.0
    cs_front: float = 1000.0
    cs_rear: float = 1100.0
    kt: float = 190_000.0

    def half_car(self) -> HalfCarParams:
        """One side of this car as the half car of eq. 4.3 (half body mass and pitch inertia)."""
        return HalfCarParams(
            m2=self.m2 / 2, i_pitch=self.i_pitch / 2, a=self.a, b=self.b, m1f=self.m1, m1r=self.m1,
            ksf=self.ks_front, ksr=self.ks_rear, csf=self.cs_front, csr=self.cs_rear, ktf=self.kt, ktr=self.kt,
        )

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


# The chapter's damper (Table 4.5). Controllable Coulomb force is only 315..493 N over 0..2 A next to 1317 N s/m viscous.
CHAPTER_DAMPER = BinghamParams(cs=1317.0, a1=18.98, a2=51.22, a3=314.77)

# A realistic passenger-car MR damper (the default wherever control is demonstrated).
# Sources: LORD RD-8040-1 MR damper product bulletin (peak force > 2447 N at 1 A and 51 mm/s,
# < 667 N at 0 A and 203 mm/s; 2 A intermittent), and the Delphi MagneRide corner damper
# data summarised in Dixon, "The Shock Absorber Handbook", 2nd ed., ch. 11 (yield force
# ~0.1 kN off-state to several kN on-state, low off-state viscous damping).
# Fitted here as: F_MR(0 A) = 40 N, F_MR(1 A) = 1180 N, F_MR(2 A) = 2920 N; cs = 100 N s/m,
# so the damper gives about 50-100 N at 0 A over 0.1-0.5 m/s and a few kN at 2 A.
# The off-state is what "passive (constant minimum current)" rides on: with 120 N of yield
# and 400 N s/m at 0 A (the first version of this preset) the minimum-current car is
# already friction-damped and harsh, and no semi-active law gained more than ~5 %.
AUTOMOTIVE_DAMPER = BinghamParams(cs=100.0, a1=300.0, a2=840.0, a3=40.0)

DAMPER_PRESETS: dict[str, BinghamParams] = {
    "automotive": AUTOMOTIVE_DAMPER,
    "chapter": CHAPTER_DAMPER,
}
DEFAULT_DAMPER = "automotive"


@dataclass(frozen=True)
class LagParams:
    """Driver + coil chain: pure delay then first-order lag, separate for rising and falling
    current (Table 4.4: rising faster than falling). All in seconds.

    Default: the coil current reaches 63 % of a step after 7+12 = 19 ms rising and
    12+18 = 30 ms falling. Through the automotive damper's quadratic F_MR(I) the force
    (what the bench measures, Table 4.4's figure) then reaches 63 % after 21.2 ms rising
    and 26.7 ms falling on average over the 0.5-2 A steps, against the chapter's 21.25 and
    26.5 ms (controllers.identification.expected_step_times).
    """

    dead_time_rise: float = 0.007
    time_constant_rise: float = 0.012
    dead_time_fall: float = 0.012
    time_constant_fall: float = 0.018

    @property
    def total_rise(self) -> float:
        """Dead time plus time constant for a rising step [s]."""
        return self.dead_time_rise + self.time_constant_rise

    @property
    def total_fall(self) -> float:
        """Dead time plus time constant for a falling step [s]."""
        return self.dead_time_fall + self.time_constant_fall


DEPRECATED_NAMES = {"seed": "chapter"}
"""Old preset names still accepted for one release (damper presets, SMC gain presets): the
chapter's Table 4.5 damper and printed SMC gains were once the preset ``seed``."""
_warned: set[str] = set()


def current_name(name: str) -> str:
    """`name`, or the current name of a deprecated preset name (one line on stderr, once per
    process and name)."""
    new = DEPRECATED_NAMES.get(name)
    if new is None:
        return name
    if name not in _warned:
        _warned.add(name)
        print(f"warning: preset name {name!r} is deprecated, use {new!r}", file=sys.stderr, flush=True)
    return new


def damper_preset(name: str) -> BinghamParams:
    """Look up a damper preset by name (a deprecated name, see DEPRECATED_NAMES, with a warning);
    ValueError names the known presets."""
    try:
        return DAMPER_PRESETS[current_name(name)]
    except KeyError:
        raise ValueError(f"unknown damper preset {name!r}; known: {', '.join(DAMPER_PRESETS)}") from None
