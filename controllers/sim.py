"""In-process closed-loop simulation for design work: quarter car (eq. 4.33-4.34) + lagged MR
damper (eq. 4.32 with dead time and first-order rise/fall, Table 4.4) or an ideal force
actuator + a control law (controllers.laws) + optionally the steady-state Kalman estimator.

Numerics (fixed step). The controller runs every ``dt`` (default 2 ms, the rig's 500 Hz);
the plant is stepped ``substeps`` times per control sample (default 4, 0.5 ms) by the exact
zero-order-hold discretisation of eq. 4.34 (x_{n+1} = Phi x_n + Gu u_n + Gw w_n, w at the
mid-step; controllers.stepper.QuarterCarStepper, one car). The MR damper's Coulomb term F_MR sgn(v) is taken implicitly: u_n =
F_MR sat(v_{n+1}/v_eps), solved exactly (the map is monotone and piecewise linear), which is
stable at any step and sticks correctly near v = 0 (v_eps = 1 mm/s, the inverse's dead band).

Damper lag (``lag``): a float tau [s] is the pure dead time of eq. 4.34 (u(t - tau));
a LagParams is a dead time then a first-order lag, rise and fall separately (Table 4.4). The
lag acts on the commanded Coulomb level F_MR(I_cmd) (MR) or on the commanded force (ideal);
the MR damper applies its present level with the sign of the present v (eq. 4.33).

Inputs: ``bump_input`` (eq. 4.44: 30 km/h, 0.1 m, 0.06 m) and ``random_input`` (4.4.3.2:
grade B, 70 km/h, Gq(n0) = 64e-6 m^3, cut-off 0.1 Hz, filtered white noise of eq. 4.17 from
controllers.road).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers import road
from controllers.lag import LagLine
from controllers.laws.base import ControlLaw, Measurement
from controllers.models import quarter_car
from controllers.params import BinghamParams, LagParams, QuarterCarParams
from controllers.stepper import QuarterCarStepper

V_EPS = 1e-3
"""Regularisation of sgn(v) in the plant [m/s]."""
ACTUATORS = ("mr", "ideal")
BUMP = {"speed_m_s": 30.0 / 3.6, "length_m": 0.1, "height_m": 0.06}
RANDOM = {"speed_m_s": 70.0 / 3.6, "gq_n0": 64e-6, "cutoff_hz": 0.1}


@dataclass
class RoadInput:
    """Post displacement x0 [m] sampled every plant step h [s]; kind 'bump' or 'random';
    t0 [s] the bump's start (0 for random); metrics are taken from ``skip`` [s] on."""

    x0: np.ndarray
    h: float
    kind: str
    t0: float = 0.0
    skip: float = 0.0

    @property
    def duration(self) -> float:
        return (len(self.x0) - 1) * self.h


def bump_input(duration: float = 3.0, h: float = 0.0005, start: float = 0.05, speed_m_s: float = BUMP["speed_m_s"],
               length_m: float = BUMP["length_m"], height_m: float = BUMP["height_m"]) -> RoadInput:
    """The bump of eq. 4.44 starting at ``start`` [s], sampled every h [s]."""
    t = np.arange(int(round(duration / h)) + 1) * h
    return RoadInput(road.bump(t - start, height_m, length_m, speed_m_s), h, "bump", t0=start)


def random_input(duration: float = 20.0, h: float = 0.0005, seed: int = 0, speed_m_s: float = RANDOM["speed_m_s"],
                 gq_n0: float = RANDOM["gq_n0"], cutoff_hz: float = RANDOM["cutoff_hz"], skip: float = 2.0) -> RoadInput:
    """Random road of 4.4.3.2 by eq. 4.17 (controllers.road.filtered_white_noise), the
    cut-off n00 = cutoff_hz / u; metrics skip the first ``skip`` seconds."""
    n = int(round(duration / h)) + 1
    x0 = road.filtered_white_noise(gq_n0, speed_m_s, 1.0 / h, n * h, rng=seed, n00=cutoff_hz / speed_m_s)[:n]
    return RoadInput(np.asarray(x0, float), h, "random", skip=skip)


@dataclass
class SimResult:
    """Time histories at the plant step h: t [s], body_accel [m/s^2], deflection x2-x1 [m],
    tyre_defl x1-x0 [m], tyre_load kt (x0-x1) [N], u applied [N]; per control sample:
    u_cmd [N], current [A]. diverged: the run was stopped (|state| beyond bounds)."""

    t: np.ndarray
    body_accel: np.ndarray
    deflection: np.ndarray
    tyre_defl: np.ndarray
    tyre_load: np.ndarray
    u: np.ndarray
    u_cmd: np.ndarray
    current: np.ndarray
    road: RoadInput
    diverged: bool = False
    info: dict = field(default_factory=dict)

    def _window(self) -> slice:
        start = int(round(self.road.skip / self.road.h))
        return slice(start, len(self.t))

    def rms(self) -> dict[str, float]:
        """RMS of body acceleration [m/s^2], deflection [m], tyre deflection [m] and tyre
        load [N] after ``road.skip``; inf when diverged."""
        if self.diverged:
            return dict.fromkeys(("body_accel", "deflection", "tyre_defl", "tyre_load"), math.inf)
        w = self._window()
        return {k: float(np.sqrt(np.mean(np.square(getattr(self, k)[w]))))
                for k in ("body_accel", "deflection", "tyre_defl", "tyre_load")}

    def peaks(self) -> dict[str, float]:
        """Peak |value| of each response (inf when diverged)."""
        if self.diverged:
            return dict.fromkeys(("body_accel", "deflection", "tyre_defl", "tyre_load"), math.inf)
        return {k: float(np.max(np.abs(getattr(self, k)))) for k in ("body_accel", "deflection", "tyre_defl", "tyre_load")}

    def settling_time(self, name: str, band: float, final_window: float = 0.2) -> float:
        """Time [s] from the input's start t0 after which the response stays within band of
        its final value (the mean over the last final_window seconds: Coulomb friction can
        hold a small static deflection)."""
        if self.diverged:
            return math.inf
        y = getattr(self, name)
        n_final = max(1, int(round(final_window / self.road.h)))
        y = np.abs(y - float(np.mean(y[-n_final:])))
        out = np.nonzero(y > band)[0]
        if len(out) == 0:
            return 0.0
        last = out[-1]
        if last >= len(y) - 1:
            return math.inf
        return float(self.t[last + 1] - self.road.t0)


def simulate(
    law: ControlLaw,
    road_input: RoadInput,
    *,
    damper: BinghamParams | None = None,
    lag: float | LagParams = 0.028,
    actuator: str = "mr",
    params: QuarterCarParams | None = None,
    dt: float = 0.002,
    estimator=None,
    noise_std: tuple[float, float, float] | None = None,
    noise_seed: int = 1,
    max_deflection: float = 1.0,
) -> SimResult:
    """Run ``law`` in closed loop on the quarter car over ``road_input``.

    damper: BinghamParams (default: the law's); lag: float tau [s] (pure dead time) or
    LagParams; actuator 'mr' (semi-active Bingham damper, eq. 4.32-4.33) or 'ideal' (the
    commanded u, lagged, is applied as is); estimator: None (the law sees the true state,
    "full-state measurement") or an object with step(accel, deflection, tyre_load, x0, u)
    -> x^ (controllers.estimator.SteadyStateEstimator), fed with the measurements (+ noise
    of std noise_std = (accel, deflection, tyre_load)) and the applied force of the last
    sample. The run stops as diverged when |x2 - x1| > max_deflection [m].
    """
    if actuator not in ACTUATORS:
        raise ValueError(f"actuator must be one of {', '.join(ACTUATORS)}, got {actuator!r}")
    p = params or law.params
    d = damper or law.damper
    h = road_input.h
    sub = int(round(dt / h))
    if sub < 1 or abs(sub * h - dt) > 1e-12:
        raise ValueError(f"control step dt = {dt} s must be a multiple of the road step {h} s")
    model = quarter_car(p, cs=d.cs)
    plant = QuarterCarStepper(model.A, model.B[:, 0], model.E[:, 0], h)
    free, force = plant.free, plant.force
    a2 = [float(v) for v in model.A[2]]
    b2 = float(model.B[2, 0])
    kt = p.kt
    g3 = -plant.gain(3)  # > 0: u decelerates v
    inv_eps = 1.0 / V_EPS
    mr = actuator == "mr"
    lagger = LagLine(lag, h)
    f_min = d.coulomb_force(d.i_min)
    a1c, a2c, a3c = d.a1, d.a2, d.a3
    if mr:
        lagger.reset(f_min)
    x0s = road_input.x0
    n_steps = (len(x0s) - 1) // sub
    n_fine = n_steps * sub
    acc = np.zeros(n_fine + 1)
    dfl = np.zeros(n_fine + 1)
    tyr = np.zeros(n_fine + 1)
    uap = np.zeros(n_fine + 1)
    ucmd = np.zeros(n_steps)
    cur = np.zeros(n_steps)
    rng = np.random.default_rng(noise_seed) if noise_std is not None else None
    noise = rng.standard_normal((n_steps, 3)) * np.asarray(noise_std) if rng is not None else None
    law.reset()
    if estimator is not None:
        estimator.reset()
    s = plant.zero()
    s0, s1 = s[0], s[1]  # deflection inputs of the first sample
    u = 0.0
    accel = 0.0
    diverged = False
    k_fine = 0
    for k in range(n_steps):
        w = float(x0s[k_fine])
        tyre_load = kt * (w - (s0 - s1))
        if estimator is None:
            est = s
            meas = Measurement(accel, s1, w, tyre_load)
        else:
            if noise is not None:
                za, zd, zt = accel + noise[k, 0], s1 + noise[k, 1], tyre_load + noise[k, 2]
            else:
                za, zd, zt = accel, s1, tyre_load
            meas = Measurement(za, zd, w, zt)
            est = estimator.step(za, zd, zt, w, u)
        u_c, i_c = law.step(meas, est)
        ucmd[k] = u_c
        cur[k] = i_c
        level = (a1c * i_c + a2c) * i_c + a3c if mr else u_c
        for _ in range(sub):
            y = lagger(level)
            wm = 0.5 * (float(x0s[k_fine]) + float(x0s[k_fine + 1]))
            n = free(s, wm)
            n3 = n[3]
            if mr:
                gy = g3 * y
                if n3 - gy > V_EPS:
                    u = y
                elif n3 + gy < -V_EPS:
                    u = -y
                else:
                    u = y * (n3 / (1.0 + gy * inv_eps)) * inv_eps
            else:
                u = y
            s = force(n, u)
            s0, s1, s2, s3 = s
            k_fine += 1
            accel = a2[0] * s0 + a2[1] * s1 + a2[2] * s2 + a2[3] * s3 + b2 * u
            acc[k_fine] = accel
            dfl[k_fine] = s1
            tyr[k_fine] = s0 - s1 - float(x0s[k_fine])
            uap[k_fine] = u
        if not abs(s1) < max_deflection:
            diverged = True
            break
    t = np.arange(n_fine + 1) * h
    end = k_fine + 1
    return SimResult(
        t=t[:end], body_accel=acc[:end], deflection=dfl[:end], tyre_defl=tyr[:end], tyre_load=-kt * tyr[:end],
        u=uap[:end], u_cmd=ucmd[: k + 1], current=cur[: k + 1], road=road_input, diverged=diverged,
        info={"law": law.name, "actuator": actuator, "lag": lag if isinstance(lag, float) else repr(lag)},
    )
