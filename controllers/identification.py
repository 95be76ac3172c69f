"""Damper identification from bench records (section 4.4.2.1, Table 4.4; Bingham eq. 4.32).

Pure math on arrays: step-response lag figures and the Bingham least-squares fit. The bench
session that records the data lives in rig/bench/identify.py.

Lag definitions (stated in the output and the README). For one current step commanded at
t_cmd, with the force settled at F_before before and F_after at the end of the hold,
r(t) = (F(t) - F_before) / (F_after - F_before) is the normalised force response. The coil
current follows a dead time then a first-order lag, g(t) = 1 - exp(-(t - t_cmd - dead_time)
/ time_constant), and the Bingham force (eq. 4.32) is quadratic in the current, so the
force response is exactly r = b g + (1 - b) g^2 with one shape factor b in [0, 2]
(b = 1 when F is linear in I). b comes from the settled force levels of the whole test
(a quadratic through |F| against current); dead time and time constant are then fitted by
least squares, and
  * dead_time, time_constant: the fitted current lag [s];
  * t10, t63, t90: time from t_cmd until the fitted r reaches 0.10, 0.63, 0.90 [s];
  * response lag (the Table 4.4 figure) = t63.
Reading the times off the fit instead of off the raw samples keeps sensor noise (1 N on a
30 N step for the chapter's damper) from moving the first crossing by whole samples.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from controllers.params import BinghamParams, LagParams

LAG_FIGURES = ("dead_time", "time_constant", "t10", "t63", "t90")

LAG_DEFINITION = (
    "times from the commanded current step (sample time of the command) to 10/63/90 % of the "
    "force change (F_before = mean of the 0.1 s before the step, F_after = mean of the last "
    "0.1 s of the hold), read off a least-squares fit of dead time + first-order coil current "
    "through the quadratic Bingham force (r = b g + (1-b) g^2); dead_time and time_constant are "
    "that fit's current lag; response lag (Table 4.4) = t63"
)


@dataclass(frozen=True)
class StepLag:
    """Lag figures of one current step, all in seconds from the commanded step."""

    current_from: float
    current_to: float
    force_change: float
    dead_time: float
    time_constant: float
    t10: float
    t63: float
    t90: float
    fit_rms: float
    shape: float = 1.0

    @property
    def rising(self) -> bool:
        return self.current_to > self.current_from

    @property
    def label(self) -> str:
        """Transition label like '0-1.0A' or '1.0-0A'."""
        return f"{_fmt_current(self.current_from)}-{_fmt_current(self.current_to)}A"

    def as_dict(self) -> dict:
        out = asdict(self)
        out["label"] = self.label
        out["rising"] = self.rising
        return out


def _fmt_current(current: float) -> str:
    return "0" if abs(current) < 1e-9 else f"{current:.1f}"


class NoResponseError(ValueError):
    """The force did not respond to a current step (no fake lag is reported)."""


def _first_crossing(t: np.ndarray, r: np.ndarray, level: float) -> float:
    """Time where r first reaches level, linearly interpolated; nan if never (initial guesses)."""
    above = np.nonzero(r >= level)[0]
    if above.size == 0:
        return math.nan
    k = int(above[0])
    if k == 0:
        return float(t[0])
    r0, r1 = r[k - 1], r[k]
    frac = (level - r0) / (r1 - r0) if r1 != r0 else 0.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def fopdt_response(t: np.ndarray, dead_time: float, time_constant: float) -> np.ndarray:
    """Unit dead-time-plus-first-order step response at times t after the step [s]."""
    shifted = np.clip(t - dead_time, 0.0, None)
    return 1.0 - np.exp(-shifted / max(time_constant, 1e-6))


def force_response(t: np.ndarray, dead_time: float, time_constant: float, shape: float) -> np.ndarray:
    """Normalised force response r = b g + (1 - b) g^2 of a Bingham damper whose current
    follows the first-order-plus-dead-time response g (module docstring)."""
    g = fopdt_response(t, dead_time, time_constant)
    return shape * g + (1.0 - shape) * g * g


def response_time(level: float, dead_time: float, time_constant: float, shape: float) -> float:
    """Time [s] at which force_response reaches level (0 < level < 1)."""
    if abs(1.0 - shape) < 1e-9:
        g = level
    else:
        g = (-shape + math.sqrt(shape * shape + 4.0 * (1.0 - shape) * level)) / (2.0 * (1.0 - shape))
    return dead_time - time_constant * math.log(1.0 - g)


def settled_forces(t: np.ndarray, force: np.ndarray, t_cmd: float, settle_window: float = 0.1) -> tuple[float, float]:
    """(F_before, F_after) [N]: mean force over settle_window [s] before t_cmd and over the
    last settle_window of the record."""
    t = np.asarray(t, dtype=float)
    force = np.asarray(force, dtype=float)
    if t.shape != force.shape or t.size < 8:
        raise ValueError("step record needs matching time and force arrays of at least 8 samples")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(force))):
        raise ValueError("step record holds NaN or inf")
    before = force[(t < t_cmd) & (t >= t_cmd - settle_window)]
    after = force[t >= t[-1] - settle_window]
    if before.size == 0 or after.size == 0:
        raise ValueError("step record too short for the settle window")
    return float(before.mean()), float(after.mean())


def within_window_slope(force_windows: list[np.ndarray], velocity_windows: list[np.ndarray]) -> float:
    """Viscous coefficient cs [N s/m] from settled windows at constant current: the pooled
    within-window regression of force on measured rod velocity. On a bench driven by a
    quantised displacement setpoint the rod speed ripples, and cs times that ripple is most
    of the force noise; removing it leaves the coil's force."""
    num = den = 0.0
    for f, v in zip(force_windows, velocity_windows):
        ok = np.isfinite(f) & np.isfinite(v)
        if ok.sum() < 3:
            continue
        dv = v[ok] - v[ok].mean()
        num += float(dv @ (f[ok] - f[ok].mean()))
        den += float(dv @ dv)
    return num / den if den > 0 else 0.0


def coulomb_curve(currents: np.ndarray, settled_force_magnitudes: np.ndarray) -> tuple[float, float, float]:
    """Quadratic c2 I^2 + c1 I + c0 through the settled |force| at each current [N]; at
    constant rod speed this is F_MR(I) of eq. 4.32 plus the constant viscous part."""
    c2, c1, c0 = np.polyfit(np.asarray(currents, float), np.asarray(settled_force_magnitudes, float), 2)
    return float(c2), float(c1), float(c0)


def bingham_shape(curve: tuple[float, float, float], current_from: float, current_to: float) -> float:
    """Shape factor b of r = b g + (1 - b) g^2 for a step on the quadratic force curve:
    b = F'(I0) (I1 - I0) / (F(I1) - F(I0)), clipped to [0, 2]."""
    c2, c1, _ = curve
    delta_i = current_to - current_from
    delta_f = c2 * (current_to**2 - current_from**2) + c1 * delta_i
    if abs(delta_f) < 1e-12:
        return 1.0
    return float(np.clip((2.0 * c2 * current_from + c1) * delta_i / delta_f, 0.0, 2.0))


def analyse_step(
    t: np.ndarray,
    force: np.ndarray,
    t_cmd: float,
    current_from: float,
    current_to: float,
    settle_window: float = 0.1,
    min_force_change: float = 10.0,
    shape: float | None = None,
) -> StepLag:
    """Lag figures of one step (see module docstring for the definitions).

    t [s] and force [N] cover the hold before the step and the hold after it; t_cmd [s] is
    when the new current was commanded. F_before is the mean over the settle_window before
    t_cmd, F_after the mean over the last settle_window of the record. shape: the force
    curve's factor b (bingham_shape) when known from the settled levels of the whole test;
    None fits it too, which is less well conditioned under noise. Raises NoResponseError
    when |F_after - F_before| < min_force_change [N] or the force never gets to 90 % of
    its change.
    """
    t = np.asarray(t, dtype=float)
    force = np.asarray(force, dtype=float)
    f_before, f_after = settled_forces(t, force, t_cmd, settle_window)
    change = f_after - f_before
    if abs(change) < min_force_change:
        raise NoResponseError(
            f"force did not respond to the {current_from:g}-{current_to:g} A step "
            f"(change {change:.1f} N < {min_force_change:g} N)"
        )
    mask = t >= t_cmd
    ts = t[mask] - t_cmd
    r = (force[mask] - f_before) / change
    raw10, raw63, raw90 = (_first_crossing(ts, r, lvl) for lvl in (0.10, 0.63, 0.90))
    if math.isnan(raw90):
        raise NoResponseError(
            f"force never reached 90 % of its change after the {current_from:g}-{current_to:g} A step"
        )
    fit_mask = ts <= 4.0 * raw90 + 0.02
    tf, rf = ts[fit_mask], r[fit_mask]
    guess_dead = max(raw10 - 0.1 * (raw63 - raw10), 0.0)
    guess_tc = max(raw63 - guess_dead, 1e-3)
    from scipy.optimize import least_squares  # imported on use: keeps `rig` start-up fast

    if shape is None:
        sol = least_squares(
            lambda p: force_response(tf, p[0], p[1], p[2]) - rf,
            x0=[guess_dead, guess_tc, 1.0],
            bounds=([0.0, 1e-4, 0.0], [1.0, 1.0, 2.0]),
            x_scale=[0.01, 0.01, 1.0],
        )
        dead, tc, shape = (float(v) for v in sol.x)
    else:
        sol = least_squares(
            lambda p: force_response(tf, p[0], p[1], shape) - rf,
            x0=[guess_dead, guess_tc],
            bounds=([0.0, 1e-4], [1.0, 1.0]),
            x_scale=[0.01, 0.01],
        )
        dead, tc = (float(v) for v in sol.x)
    t10, t63, t90 = (response_time(lvl, dead, tc, shape) for lvl in (0.10, 0.63, 0.90))
    fit_rms = float(np.sqrt(np.mean(sol.fun**2)))
    return StepLag(current_from, current_to, change, dead, tc, t10, t63, t90, fit_rms, shape)


def summarise_lags(steps: list[StepLag]) -> dict[str, dict[str, dict[str, float]]]:
    """Mean and std (ddof=0) of each lag figure per transition label, in seconds."""
    groups: dict[str, list[StepLag]] = {}
    for step in steps:
        groups.setdefault(step.label, []).append(step)
    summary: dict[str, dict[str, dict[str, float]]] = {}
    for label, items in groups.items():
        summary[label] = {
            fig: {
                "mean": float(np.mean([getattr(s, fig) for s in items])),
                "std": float(np.std([getattr(s, fig) for s in items])),
            }
            for fig in LAG_FIGURES
        }
        summary[label]["n"] = len(items)  # type: ignore[assignment]
    return summary


def lag_model_from_steps(steps: list[StepLag]) -> LagParams:
    """Driver lag model (dead time + first-order, rise/fall) from the fitted steps.

    The fit is on force, not current; with a Bingham F_MR(I) the force response is close to,
    but not exactly, the current's first-order response. These are the figures a controller
    needs, since it acts on force.
    """
    rising = [s for s in steps if s.rising]
    falling = [s for s in steps if not s.rising]
    if not rising or not falling:
        raise ValueError("need both rising and falling steps for a lag model")
    return LagParams(
        dead_time_rise=float(np.mean([s.dead_time for s in rising])),
        time_constant_rise=float(np.mean([s.time_constant for s in rising])),
        dead_time_fall=float(np.mean([s.dead_time for s in falling])),
        time_constant_fall=float(np.mean([s.time_constant for s in falling])),
    )


def expected_step_times(
    lag: LagParams, damper: BinghamParams, current_from: float, current_to: float
) -> dict[str, float]:
    """The configured model's t10/t63/t90 of the force for a current step [s].

    The coil current follows the command through a dead time then a first-order lag
    (time constant per direction); the force is F_MR(I) (eq. 4.32) at constant velocity, so
    the force fraction r is (F_MR(I(t)) - F_MR(I0)) / (F_MR(I1) - F_MR(I0)). Solved exactly.
    """
    rising = current_to > current_from
    dead = lag.dead_time_rise if rising else lag.dead_time_fall
    tc = lag.time_constant_rise if rising else lag.time_constant_fall
    f0, f1 = damper.coulomb_force(current_from), damper.coulomb_force(current_to)
    out = {}
    for name, level in (("t10", 0.10), ("t63", 0.63), ("t90", 0.90)):
        target = f0 + level * (f1 - f0)
        # current that gives the target force: a1 I^2 + a2 I + a3 = target
        current = _current_for_coulomb(damper, target, current_from, current_to)
        frac = (current - current_from) / (current_to - current_from)
        out[name] = dead - tc * math.log(1.0 - frac)
    return out


def _current_for_coulomb(damper: BinghamParams, force: float, lo: float, hi: float) -> float:
    a1, a2, a3 = damper.a1, damper.a2, damper.a3 - force
    if abs(a1) < 1e-12:
        return -a3 / a2
    disc = math.sqrt(max(a2 * a2 - 4 * a1 * a3, 0.0))
    roots = [(-a2 + disc) / (2 * a1), (-a2 - disc) / (2 * a1)]
    lo_, hi_ = min(lo, hi) - 1e-9, max(lo, hi) + 1e-9
    for root in roots:
        if lo_ <= root <= hi_:
            return root
    raise ValueError("force outside the step's range")


@dataclass(frozen=True)
class BinghamFit:
    """Least-squares Bingham parameters (eq. 4.32) with fit quality."""

    cs: float
    a1: float
    a2: float
    a3: float
    r_squared: float
    rms_residual: float
    samples: int

    def params(self, i_min: float = 0.0, i_max: float = 2.0) -> BinghamParams:
        return BinghamParams(cs=self.cs, a1=self.a1, a2=self.a2, a3=self.a3, i_min=i_min, i_max=i_max)


def fit_bingham(
    velocity: np.ndarray, current: np.ndarray, force: np.ndarray, min_speed: float = 0.02
) -> BinghamFit:
    """Fit F = cs v + (a1 I^2 + a2 I + a3) sgn(v) (eq. 4.32) by linear least squares.

    velocity [m/s], current [A] (the settled coil current), force [N]. Samples with
    |v| < min_speed [m/s] are left out: near v = 0 the damper is in its pre-yield region,
    where the Bingham sgn(v) does not describe it.
    """
    v = np.asarray(velocity, dtype=float)
    i = np.asarray(current, dtype=float)
    f = np.asarray(force, dtype=float)
    keep = np.abs(v) >= min_speed
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(i)) and np.all(np.isfinite(f))):
        raise ValueError("force-velocity record holds NaN or inf")
    v, i, f = v[keep], i[keep], f[keep]
    if v.size < 10 or np.unique(np.round(i, 3)).size < 3:
        raise ValueError("need at least 10 samples above min_speed at 3 or more currents to fit a1, a2, a3")
    sgn = np.sign(v)
    design = np.column_stack([v, i * i * sgn, i * sgn, sgn])
    coef, *_ = np.linalg.lstsq(design, f, rcond=None)
    residual = f - design @ coef
    ss_res = float(residual @ residual)
    ss_tot = float(((f - f.mean()) ** 2).sum())
    return BinghamFit(
        cs=float(coef[0]),
        a1=float(coef[1]),
        a2=float(coef[2]),
        a3=float(coef[3]),
        r_squared=1.0 - ss_res / ss_tot if ss_tot > 0 else 0.0,
        rms_residual=float(np.sqrt(ss_res / f.size)),
        samples=int(f.size),
    )
