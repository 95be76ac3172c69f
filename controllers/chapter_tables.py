"""Our versions of the chapter's Tables 4.6-4.8 (section 4.4.3) from the in-process
simulation (controllers.sim), beside the chapter's printed numbers.

- Table 4.6: bump of eq. 4.44 (30 km/h, 0.1 m, 0.06 m), lag 28 ms: peak responses and
  settling times of passive (constant minimum current), controller I and controller II,
  under both actuator assumptions (ideal force actuator; MR damper).
- Tables 4.7 / 4.8: random road of 4.4.3.2 (grade B, 70 km/h): RMS responses over lags
  0-45 ms for controller I (ring-buffer window = the lag; K designed for 28 ms) and
  controller II (no window, K designed for tau = 0), plus rows just below and above each
  controller's computed exact delay margin (controllers.delay), both actuators.
Lag model: the pure dead time of eq. 4.34. Settling time: the time from the bump's start
after which |response| stays within 5 % of the passive peak of the same response.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from controllers import delay, sim
from controllers.laws import make_law
from controllers.params import damper_preset
from controllers.smc_design import chapter_gains, design_smc

CHAPTER_TABLE_4_6 = {
    # response: {law: (peak, settling time s)}; acceleration m/s^2, displacements cm
    "body_accel_mps2": {"passive": (10.43, 1.52), "controller_i": (5.02, 0.37), "controller_ii": (8.57, 0.68)},
    "deflection_cm": {"passive": (10.23, 1.78), "controller_i": (6.27, 1.15), "controller_ii": (8.18, 1.43)},
    "tyre_defl_cm": {"passive": (1.97, 1.68), "controller_i": (1.44, 0.45), "controller_ii": (1.51, 0.72)},
}
CHAPTER_TABLE_4_7 = {  # lag ms: (body accel m/s^2, deflection cm, tyre defl cm), controller I
    0: (0.374, 0.656, 0.192), 5: (0.403, 0.685, 0.198), 10: (0.421, 0.711, 0.204),
    15: (0.458, 0.741, 0.207), 20: (0.492, 0.780, 0.213), 25: (0.507, 0.787, 0.219),
    30: (0.514, 0.225, 0.225), 35: (0.856, 1.007, 0.349), 40: (1.545, 1.137, 0.408),
    45: (2.793, 1.392, 0.577),
}
"""Table 4.7 as printed. Known slip (DESIGN.md): the 30 ms deflection 0.225 is out of line
(it repeats the tyre column; the neighbours suggest ~0.79-0.9)."""
CHAPTER_TABLE_4_8 = {  # controller II
    0: (0.353, 0.637, 0.178), 5: (0.423, 0.721, 0.204), 10: (0.472, 0.777, 0.216),
    15: (0.591, 0.803, 0.217), 20: (0.714, 0.821, 0.224), 25: (0.911, 0.935, 0.315),
    30: (1.209, 0.910, 0.331), 35: (1.515, 1.118, 0.352), 40: (1.883, 1.469, 0.497),
    45: (3.661, 1.988, 0.612),
}
CHAPTER_CRITICAL_LAG_S = 0.032
LAGS_MS = (0, 5, 10, 15, 20, 25, 30, 35, 40, 45)
NOMINAL_LAG = 0.028
ACTUATORS = ("ideal", "mr")
LAWS = ("passive", "controller_i", "controller_ii")


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _law(name: str, actuator: str, damper: str, lag: float, gains: str):
    if name == "passive":
        return make_law("passive", damper=damper)
    if name == "controller_i":
        g = design_smc(damper=damper_preset(damper), tau=NOMINAL_LAG) if gains == "designed" else chapter_gains(NOMINAL_LAG)
        return make_law("smc", damper=damper, actuator=actuator, tau=lag, gains=g)
    g = design_smc(damper=damper_preset(damper), tau=0.0) if gains == "designed" else chapter_gains(0.0)
    return make_law("smc", damper=damper, actuator=actuator, tau=0.0, gains=g)


def _run(name, actuator, damper, lag, road_input, gains):
    law = _law(name, actuator, damper, lag, gains)
    return sim.simulate(law, road_input, lag=lag, actuator="mr" if name == "passive" else actuator)


LMI_CAP_S = 0.5
"""Largest lag the tables' LMI bisection tries [s]; a bound at the cap means 'every lag'."""


def margins(damper: str = "chapter", gains: str = "designed") -> dict[str, dict]:
    """Exact and LMI delay margins [s] of controllers I and II as the tables use them."""
    out = {}
    cs = damper_preset(damper).cs
    for ctl, tau in (("I", NOMINAL_LAG), ("II", 0.0)):
        g = design_smc(damper=cs, tau=tau) if gains == "designed" else chapter_gains(tau)
        A0, b, k = delay.smc_loop(g, cs=cs, controller=ctl)
        ex = delay.exact_margin(A0, b, k)
        lm = delay.lmi_margin(A0, np.asarray(b).reshape(-1, 1), k, h_max=LMI_CAP_S)
        out[ctl] = {"exact_margin_s": _num(ex.tau),
                    # certified up to the cap: treated as infinite (null), as `rig design delay-margin` does
                    "lmi_margin_s": _num(lm) if lm is not None and lm < LMI_CAP_S else None}
        if ctl == "I" and tau > 0:
            mm = delay.predictor_mismatch_margin(g, tau, cs=cs)
            out[ctl]["mismatch_margin_s"] = _num(mm.upper)
    return out


def _stable(res: sim.SimResult) -> bool:
    if res.diverged:
        return False
    y = res.deflection
    n = len(y)
    q2 = float(np.sqrt(np.mean(np.square(y[n // 4 : n // 2])))) + 1e-12
    q4 = float(np.sqrt(np.mean(np.square(y[3 * n // 4 :]))))
    return q4 < 2.0 * q2


def bump_runs(damper: str = "chapter", gains: str = "designed", actuator: str = "ideal") -> dict[str, sim.SimResult]:
    """The three bump simulations of Table 4.6 (for plots)."""
    bump = sim.bump_input(3.0)
    return {name: _run(name, actuator, damper, NOMINAL_LAG, bump, gains) for name in LAWS}


def table_4_6(damper: str = "chapter", gains: str = "designed", progress: Callable[[str], None] | None = None) -> dict:
    """Bump peaks and settling times, both actuators (module docstring)."""
    bump = sim.bump_input(3.0)
    out: dict = {}
    for act in ACTUATORS:
        res = {}
        for name in LAWS:
            if progress:
                progress(f"table 4.6 {act} {name}")
            res[name] = _run(name, act, damper, NOMINAL_LAG, bump, gains)
        rows = {}
        for key, attr, scale in (("body_accel_mps2", "body_accel", 1.0), ("deflection_cm", "deflection", 100.0),
                                 ("tyre_defl_cm", "tyre_defl", 100.0)):
            band = 0.05 * res["passive"].peaks()[attr]
            rows[key] = {
                name: {
                    "peak": _num(r.peaks()[attr] * scale),
                    "settling_s": _num(r.settling_time(attr, band)),
                    "chapter_peak": CHAPTER_TABLE_4_6[key][name][0],
                    "chapter_settling_s": CHAPTER_TABLE_4_6[key][name][1],
                }
                for name, r in res.items()
            }
            p = rows[key]["passive"]["peak"]
            for name in ("controller_i", "controller_ii"):
                q = rows[key][name]["peak"]
                rows[key][name]["peak_improvement_pct"] = _num(100.0 * (1 - q / p)) if (p and q is not None) else None
        out[act] = rows
    return out


def table_rms(controller: str, damper: str = "chapter", gains: str = "designed", duration: float = 20.0,
              extra_lags_s: tuple[float, ...] = (), progress: Callable[[str], None] | None = None) -> dict:
    """Table 4.7 (controller 'I') or 4.8 ('II'): RMS over lags, both actuators."""
    printed = CHAPTER_TABLE_4_7 if controller == "I" else CHAPTER_TABLE_4_8
    name = "controller_i" if controller == "I" else "controller_ii"
    road_input = sim.random_input(duration)
    lags = [ms / 1000.0 for ms in LAGS_MS] + [t for t in extra_lags_s if t is not None and math.isfinite(t)]
    out: dict = {}
    for act in ACTUATORS:
        rows = []
        for lag in sorted({round(x, 4) for x in lags}):
            if progress:
                progress(f"table 4.{7 if controller == 'I' else 8} {act} lag {lag * 1000:.1f} ms")
            r = _run(name, act, damper, lag, road_input, gains)
            rms = r.rms()
            ms = round(lag * 1000, 1)
            s = printed.get(int(ms)) if float(ms).is_integer() else None
            rows.append({
                "lag_ms": ms,
                "body_accel_mps2": _num(rms["body_accel"]),
                "deflection_cm": _num(rms["deflection"] * 100),
                "tyre_defl_cm": _num(rms["tyre_defl"] * 100),
                "stable": _stable(r),
                "chapter": None if s is None else {"body_accel_mps2": s[0], "deflection_cm": s[1], "tyre_defl_cm": s[2]},
            })
        out[act] = rows
    return out


def passive_rms(damper: str = "chapter", duration: float = 20.0) -> dict:
    """RMS of the passive car (constant minimum current) on the same random road."""
    r = sim.simulate(make_law("passive", damper=damper), sim.random_input(duration), lag=NOMINAL_LAG)
    rms = r.rms()
    return {"body_accel_mps2": rms["body_accel"], "deflection_cm": rms["deflection"] * 100,
            "tyre_defl_cm": rms["tyre_defl"] * 100}


def chapter_tables(damper: str = "chapter", gains: str = "designed", duration: float = 20.0,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Everything: margins, Table 4.6, 4.7, 4.8 (with rows at 0.9x and 1.1x each margin)."""
    m = margins(damper, gains)
    ext = {c: tuple(f * m[c]["exact_margin_s"] for f in (0.9, 1.1)) if m[c]["exact_margin_s"] else () for c in m}
    return {
        "damper": damper,
        "gains": gains,
        "lag_model": "pure dead time (eq. 4.34)",
        "margins": m,
        "chapter_critical_lag_s": CHAPTER_CRITICAL_LAG_S,
        "passive_random_rms": passive_rms(damper, duration),
        "table_4_6": table_4_6(damper, gains, progress),
        "table_4_7": table_rms("I", damper, gains, duration, ext["I"], progress),
        "table_4_8": table_rms("II", damper, gains, duration, ext["II"], progress),
    }
