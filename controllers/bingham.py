"""Bingham MR damper model (eq. 4.32) and its semi-active inverse.

Sign convention (eq. 4.34, see controllers.models): v = x2' - x1' is the relative velocity
of the damper [m/s]; the damper force in the direction resisting v is

    F = cs v + F_MR(I) sgn(v),   F_MR(I) = a1 I^2 + a2 I + a3          (eq. 4.32)

and u = F_MR sgn(v) [N] is the controllable part that enters eq. 4.34. A semi-active damper
can only dissipate: it delivers u with sign(u) == sign(v) and a3 <= |u| <= F_MR(i_max).

The inverse answers: which coil current [A] makes F_MR(I) sgn(v) == wanted_u?
- sign(wanted_u) != sign(v) (the force would push with the motion, i.e. need energy):
  the minimum current i_min;
- |v| inside the dead band (|v| < dead_band, default DEAD_BAND = 1 mm/s): i_min. Near v = 0
  the sign of the motion, and so the sign of the force the damper would deliver, is not
  known from a measurement with noise; asking for current there risks a force in the wrong
  direction, so the inverse asks for the least;
- |wanted_u| <= F_MR(i_min) (below the a3 residual): i_min;
- |wanted_u| >= F_MR(i_max): i_max;
- otherwise the root of a1 I^2 + a2 I + a3 = |u| on the increasing branch of F_MR (a1 = 0
  handled; a negative discriminant cannot happen inside the checked range but is mapped to
  i_max), clipped to [i_min, i_max].
NaN in any argument raises ValueError (a NaN wanted force means the law upstream is broken;
the loop must not silently turn that into a current). Parameter checks (negative or
inverted current range, non-monotone F_MR) happen when BinghamParams is constructed.

The functions are plain `math` on Python floats (no numpy) for the 500 Hz loop;
`BinghamInverse` precomputes the constants for a ~0.3 us call.
"""
from __future__ import annotations

import math

from controllers.params import BinghamParams

DEAD_BAND = 1e-3
"""Relative-velocity dead band of the inverse [m/s] (1 mm/s): below it the inverse gives i_min."""


def _check(name: str, value: float) -> None:
    if value != value:  # NaN, without a function call
        raise ValueError(f"{name} is NaN")


def force(current: float, velocity: float, params: BinghamParams) -> float:
    """Total damper force F = cs v + F_MR(I) sgn(v) [N] (eq. 4.32).

    current [A], velocity = relative velocity v [m/s]; sgn(0) = 0. The current is used as
    given (no clipping). NaN in -> ValueError.
    """
    _check("current", current)
    _check("velocity", velocity)
    fmr = (params.a1 * current + params.a2) * current + params.a3
    if velocity > 0.0:
        return params.cs * velocity + fmr
    if velocity < 0.0:
        return params.cs * velocity - fmr
    return 0.0


def controllable_force(current: float, velocity: float, params: BinghamParams) -> float:
    """u = F_MR(I) sgn(v) [N], the controllable part of eq. 4.32 as it enters eq. 4.34."""
    return force(current, velocity, params) - params.cs * velocity


def current_for_force(
    wanted_u: float, rel_velocity: float, params: BinghamParams, dead_band: float = DEAD_BAND
) -> float:
    """Coil current [A] so that F_MR(I) sgn(v) = wanted_u [N] at relative velocity v [m/s].

    wanted_u is the controllable part u of eq. 4.34 (the viscous cs v is not included; see
    current_for_damper_force for the total). Semi-active rules and edges: module docstring.
    The result is always in [params.i_min, params.i_max].
    """
    _check("wanted_u", wanted_u)
    _check("rel_velocity", rel_velocity)
    i_min = params.i_min
    if rel_velocity > dead_band:
        target = wanted_u
    elif rel_velocity < -dead_band:
        target = -wanted_u
    else:
        return i_min
    a1, a2, a3 = params.a1, params.a2, params.a3
    c = target - ((a1 * i_min + a2) * i_min + a3)
    if c <= 0.0:  # against the motion, zero, or below the F_MR(i_min) residual
        return i_min
    i_max = params.i_max
    if target >= (a1 * i_max + a2) * i_max + a3:
        return i_max
    return _root(a1, a2, target - a3, i_min, i_max)


def _root(a1: float, a2: float, c: float, i_min: float, i_max: float) -> float:
    """Root of a1 I^2 + a2 I - c = 0 on the increasing branch of F_MR, clipped."""
    disc = a2 * a2 + 4.0 * a1 * c
    if disc < 0.0:
        return i_max
    root = math.sqrt(disc)
    if a2 > 0.0:
        current = 2.0 * c / (a2 + root)  # rationalised: no cancellation, valid for a1 == 0
    else:  # a2 <= 0 needs a1 > 0 (checked in BinghamParams)
        current = (root - a2) / (2.0 * a1)
    if current < i_min:
        return i_min
    if current > i_max:
        return i_max
    return current


def current_for_damper_force(
    wanted_force: float, rel_velocity: float, params: BinghamParams, dead_band: float = DEAD_BAND
) -> float:
    """Coil current [A] for a wanted TOTAL damper force F = cs v + u [N] (eq. 4.32).

    The viscous part cs v is always there; the inverse is asked for the rest,
    u = wanted_force - cs v.
    """
    _check("wanted_force", wanted_force)
    _check("rel_velocity", rel_velocity)
    return current_for_force(wanted_force - params.cs * rel_velocity, rel_velocity, params, dead_band)


class BinghamInverse:
    """current_for_force with the constants precomputed, for the per-sample loop.

    `inv(wanted_u, v) -> A`; same rules and results as current_for_force.
    """

    __slots__ = ("_a1", "_a2", "_a3", "_f_max", "_f_min", "_i_max", "_i_min", "dead_band", "params")

    def __init__(self, params: BinghamParams, dead_band: float = DEAD_BAND) -> None:
        if not dead_band >= 0.0:
            raise ValueError(f"dead band must be >= 0 m/s, got {dead_band}")
        self.params = params
        self.dead_band = float(dead_band)
        self._a1, self._a2, self._a3 = float(params.a1), float(params.a2), float(params.a3)
        self._i_min, self._i_max = float(params.i_min), float(params.i_max)
        self._f_min = params.coulomb_force(params.i_min)
        self._f_max = params.coulomb_force(params.i_max)

    def __call__(self, wanted_u: float, rel_velocity: float) -> float:
        if wanted_u != wanted_u or rel_velocity != rel_velocity:
            raise ValueError("wanted_u or rel_velocity is NaN")
        if rel_velocity > self.dead_band:
            target = wanted_u
        elif rel_velocity < -self.dead_band:
            target = -wanted_u
        else:
            return self._i_min
        if target <= self._f_min:
            return self._i_min
        if target >= self._f_max:
            return self._i_max
        return _root(self._a1, self._a2, target - self._a3, self._i_min, self._i_max)

    def achievable(self, wanted_u: float, rel_velocity: float) -> float:
        """The u [N] the damper delivers for the current this inverse picks (eq. 4.32)."""
        return controllable_force(self(wanted_u, rel_velocity), rel_velocity, self.params)
