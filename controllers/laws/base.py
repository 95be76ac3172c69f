"""The control-law interface (one instance per corner) and the common rules around it.

A law turns one sample of measurements and the estimated quarter-car state into the wanted
controllable force u [N] (eq. 4.34 convention: u = F_MR sgn(v), v = x2' - x1'; u > 0 in the
direction of v is dissipative) and, through the Bingham inverse (eq. 4.32), a coil current [A].

Split in the python-can manner: the public ``update`` enforces the common rules (NaN check,
semi-active clipping, recording of the commanded force) over a small hook ``_wanted`` that
each law fills. Laws are deterministic (no clock, no randomness): the same inputs in the same
order give the same outputs bit for bit. ``update`` uses plain Python floats only.

Actuator assumption (``actuator``):
- ``"mr"`` (default): a semi-active MR damper. The wanted u is clipped to what the damper can
  deliver at the present relative velocity v: sign(u) = sign(v) and
  F_MR(i_min) <= |u| <= F_MR(i_max); a wanted force against the motion, or any wanted force
  inside the inverse's velocity dead band, gets F_MR(i_min) sgn(v) (the minimum current).
- ``"ideal"``: an ideal force actuator; u is passed on unclipped (what the chapter's figures
  appear to assume). ``current()`` still maps it through the Bingham inverse.
``update`` returns the clipped (commanded) force; ``last_wanted`` holds the unclipped one.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from controllers.bingham import DEAD_BAND, BinghamInverse
from controllers.params import BinghamParams, QuarterCarParams, damper_preset

ACTUATORS = ("mr", "ideal")
DEFAULT_DT = 0.002


class Measurement(NamedTuple):
    """One DAQ sample of one corner, SI units.

    body_accel x2'' [m/s^2]; deflection x2 - x1 [m]; post_disp x0 [m];
    tyre_load kt (x0 - x1) [N] (dynamic part).
    """

    body_accel: float = 0.0
    deflection: float = 0.0
    post_disp: float = 0.0
    tyre_load: float = 0.0


def resolve_damper(damper: BinghamParams | str) -> BinghamParams:
    """A BinghamParams, or a preset name from controllers.params.DAMPER_PRESETS."""
    if isinstance(damper, BinghamParams):
        return damper
    if isinstance(damper, str):
        return damper_preset(damper)
    raise ValueError(f"damper must be a preset name or BinghamParams, got {type(damper).__name__}")


def check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    """Return value as float, or raise a one-line ValueError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'} and finite, got {value!r}")
    return v


class ControlLaw:
    """Base of every law. Subclasses set ``name`` and implement ``_wanted`` (and, if they
    keep state, ``_reset`` and ``_record``).

    Common options: damper (BinghamParams or preset name, default 'automotive'),
    actuator ('mr' or 'ideal'), dt [s] (the loop's sample time, default 2 ms),
    params (QuarterCarParams, Table 4.5).
    """

    name = "base"

    def __init__(
        self,
        damper: BinghamParams | str = "automotive",
        actuator: str = "mr",
        dt: float = DEFAULT_DT,
        params: QuarterCarParams | None = None,
    ) -> None:
        if actuator not in ACTUATORS:
            raise ValueError(f"actuator must be one of {', '.join(ACTUATORS)}, got {actuator!r}")
        self.damper = resolve_damper(damper)
        self.params = params or QuarterCarParams()
        self.actuator = actuator
        self.dt = check_positive("dt", dt)
        self._inverse = BinghamInverse(self.damper)
        self._f_min = float(self.damper.coulomb_force(self.damper.i_min))
        self._f_max = float(self.damper.coulomb_force(self.damper.i_max))
        self._clip = actuator == "mr"
        self.last_wanted = 0.0
        self.last_u = 0.0

    # --- public API -------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all state (ring buffers, integrators) before a run."""
        self.last_wanted = 0.0
        self.last_u = 0.0
        self._reset()

    def update(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        """One sample: the commanded controllable force u [N] (eq. 4.34 convention).

        measurement: Measurement (or any object with its attributes); estimate: the 4-state
        x^ = [x2, x2-x1, x2', x2'-x1'] (m, m, m/s, m/s). NaN in the result -> ValueError.
        For actuator 'mr' the result is clipped to what the damper can deliver at the
        estimated v = x^[3] (module docstring), and that clipped force is what the law
        records as its own output (ring buffers of SMC laws).
        """
        wanted = self._wanted(measurement, estimate)
        if wanted != wanted:
            raise ValueError(f"{self.name}: wanted force is NaN (bad measurement or estimate)")
        u = self.semi_active(wanted, self._clip_velocity(estimate)) if self._clip else wanted
        self.last_wanted = wanted
        self.last_u = u
        self._record(u, estimate)
        return u

    def current(self, u: float, rel_velocity: float) -> float:
        """Coil current [A] for the force u [N] at relative velocity v [m/s] (Bingham
        inverse of eq. 4.32, semi-active rules, clipped to the driver range)."""
        return self._inverse(u, rel_velocity)

    def step(self, measurement: Measurement, estimate: Sequence[float]) -> tuple[float, float]:
        """update + current at the estimated v = x^[3]: returns (u [N], current [A])."""
        u = self.update(measurement, estimate)
        return u, self.current(u, self._clip_velocity(estimate))

    def semi_active(self, u: float, v: float) -> float:
        """The force the MR damper delivers [N] for a wanted u at relative velocity v."""
        if v > DEAD_BAND:
            if u <= self._f_min:
                return self._f_min
            return self._f_max if u >= self._f_max else u
        if v < -DEAD_BAND:
            if u >= -self._f_min:
                return -self._f_min
            return -self._f_max if u <= -self._f_max else u
        return self._f_min if v > 0.0 else (-self._f_min if v < 0.0 else 0.0)

    def describe(self) -> dict:
        """Parameters of this law as a JSON-friendly dict."""
        return {"law": self.name, "actuator": self.actuator, "dt_s": self.dt}

    # --- hooks ---------------------------------------------------------------------------
    def _wanted(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        raise NotImplementedError

    def _reset(self) -> None:
        pass

    def _clip_velocity(self, estimate: Sequence[float]) -> float:
        """The relative velocity v [m/s] at which the commanded force will act: the
        estimate's x^[3] here; a law that predicts over the lag returns its prediction."""
        return estimate[3]

    def _record(self, u: float, estimate: Sequence[float]) -> None:
        pass
