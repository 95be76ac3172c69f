"""Integrated structure + control optimisation of section 4.3 (GA over ks, kt, m1 with an LQG
controller designed for each individual; Tables 4.2 and 4.3, Figure 4.7).

Model: the quarter car of eq. 4.18-4.20, state X = [x1-x0, x2-x1, x1', x2'], input the
controllable damper force U [N], disturbance w = x0' the road velocity (white noise),
measurement y = x2'' (eq. 4.20) plus white sensor noise.

Road: white road velocity with one-sided PSD G_q'(f) = 4 pi^2 Gq(n0) n0^2 u (eq. 4.11,
``controllers.road.gq_velocity_temporal``), i.e. a two-sided intensity W = G_q'(f) / 2 in
the Lyapunov equation A P + P A' + G W G' = 0.

Index (eq. 4.21): J = sqrt((w1 J1^2 + w2 J2^2 + w3 J3^2) / (w1 + w2 + w3)) with
J1, J2, J3 the RMS body acceleration, dynamic tyre load kt (x1-x0) and suspension travel
x2-x1, each divided by its value for the passive suspension of the initial structure
(Table 4.2 "before"), so J = 1 for that passive car and the fitness f = 1/J is O(1), which is
what makes the chapter's stop rule delta f < 0.05 meaningful. w = (0.65, 0.25, 0.1).

LQG (eq. 4.22-4.29, ``controllers.lqg.design_lqg``): the cost is the same normalised output
cost, E[sum_i w_i (z_i / z_i,passive)^2 + rho u^2], so Q = C_z' W C_z, Nc = C_z' W D_z,
R = D_z' W D_z + rho (the Nc of eq. 4.22 is there because x2'' depends on u). RMS values come
from the closed-loop covariance (plant + Kalman filter, 8 states), not from simulation.

The GA treats U as an ideal force. `simulate_lqg` also gives the *semi-active* realisation
of the same LQG (4.3.1: "the semi-active suspension system is achieved by controlling the
damping force of a shock absorber"): U is applied only when it dissipates, U (x2'-x1') <= 0
(U acts +U on m2, -U on m1, eq. 4.18), otherwise 0, and |U| <= the controllable force of the
chapter's MR damper (Table 4.5, F_MR(2 A) = 493 N). It is a time-domain simulation with common
random numbers, used for Table 4.3's semi-active rows and the directions study.

What decides ks (README "Design studies", scripts/study_ga_lqg_directions.py):
- the force acts in parallel with the spring, so an ideal-force LQG can add or cancel any
  multiple of x2-x1: with a perfect accelerometer and free control (noise 1e-8, rho 1e-9) J
  is the same for every ks in [8000, 18000] to 1e-5, while kt (the tyre, outside the path of
  the suspension force) moves J by ~65 % and m1 by ~6 % over their ranges (`sensitivity`);
- how much ks matters then depends on what cancelling the spring costs (rho, the sensor
  noise, cs; none printed in the chapter). At rho <= 1e-7 and noise 1e-4 it is <= ~1.4 % of J
  and cs sets the sign: with cs = 1000 (the default) ks goes down (+0.09 % J at 18000), below
  cs ~ 230 N s/m it goes up (cs 100: -1.0 %, the GA ends at ks ~17400 with kt at 80000, the
  chapter's directions). At rho 1e-5 the softer spring wins at every cs (+7 % at cs 1000, +23 %
  at 100);
- passive car, white road velocity: travel variance = W (m1 + m2) / (2 cs), independent of
  ks and kt, while body acceleration grows with ks;
- semi-active realisation: a damper cannot produce the softening spring force the LQG
  wants, only a softer spring can, so J rises with ks by ~5 % over the range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.linalg as sla

from controllers import road
from controllers.design.ga import BinaryCoding, GAConfig, GAResult, Gene, run_ga
from controllers.lqg import design_lqg
from controllers.stepper import QuarterCarStepper

__all__ = [
    "CHAPTER_TABLE_4_2",
    "CHAPTER_TABLE_4_3",
    "GALQGSetup",
    "Structure",
    "effective_stiffness",
    "evaluate_structure",
    "quarter_car_418",
    "rms_lqg",
    "rms_passive",
    "run_ga_lqg",
    "sensitivity",
    "simulate_lqg",
]

# Largest controllable force of the chapter's MR damper (Table 4.5, eq. 4.32 at 2 A) [N]: the
# bound of the semi-active realisation.
SEMI_ACTIVE_UMAX = 18.98 * 2.0**2 + 51.22 * 2.0 + 314.77

OUTPUTS = ("body_accel", "tyre_load", "travel")

# The chapter's Table 4.2 (m2, m1, ks, kt) and Table 4.3 (sigma_Fd [N], sigma_x2'' [m/s^2],
# sigma_(x2-x1) [m]; method 1 = integrated, method 2 = LQG on the initial structure).
CHAPTER_TABLE_4_2 = {
    "before": {"m2": 300.0, "m1": 34.0, "ks": 14000.0, "kt": 120000.0},
    "after": {"m2": 300.0, "m1": 32.0, "ks": 15200.0, "kt": 100670.0},
}
CHAPTER_TABLE_4_3 = {
    20.0: {"method1": (168.1779, 0.8987, 0.0411), "method2": (344.0955, 1.7045, 0.0459)},
    30.0: {"method1": (170.5303, 0.9077, 0.0634), "method2": (349.2768, 1.7282, 0.0741)},
}


@dataclass(frozen=True)
class Structure:
    """Quarter-car structure parameters of Table 4.2 (kg, N/m) and damper cs [N s/m]."""

    ks: float = 14000.0
    kt: float = 120000.0
    m1: float = 34.0
    m2: float = 300.0
    cs: float = 1000.0


@dataclass(frozen=True)
class GALQGSetup:
    """Everything an evaluation needs (picklable; sent to the workers).

    gq_n0 [m^3]: the chapter's 256e-6 (it calls it "level B" but that is Table 4.1's grade C);
    speed [m/s]; weights: (w1, w2, w3) of eq. 4.21; rho [1/N^2]: control weight in the LQG
    cost; accel_noise: sensor noise intensity on y = x2'' [(m/s^2)^2 s];
    reference: passive RMS (accel, tyre load, travel) of the initial structure, the
    normalisation of eq. 4.21 (filled by `with_reference`)."""

    base: Structure = Structure()
    gq_n0: float = 256e-6
    speed: float = 20.0
    weights: tuple[float, float, float] = (0.65, 0.25, 0.1)
    rho: float = 1e-7
    accel_noise: float = 1e-4
    reference: tuple[float, float, float] | None = None
    bounds: dict[str, tuple[float, float]] = field(default_factory=lambda: {
        "ks": (8000.0, 18000.0), "kt": (80000.0, 180000.0), "m1": (30.0, 40.0)})

    def with_reference(self) -> GALQGSetup:
        return replace(self, reference=tuple(rms_passive(self.base, self.road_intensity())))

    def road_intensity(self, speed: float | None = None) -> float:
        """Two-sided white-noise intensity of the road velocity [m^2/s] (eq. 4.11 / 2)."""
        return 0.5 * road.gq_velocity_temporal(speed or self.speed, self.gq_n0)


def quarter_car_418(s: Structure) -> dict[str, np.ndarray]:
    """Matrices of eq. 4.19-4.20 and the performance outputs z = [x2'', kt (x1-x0), x2-x1].

    Returns A (4x4), B (4x1), G (4x1), C (1x4), D (1x1) for y = x2'', Cz (3x4), Dz (3x1)."""
    ks, kt, m1, m2, cs = s.ks, s.kt, s.m1, s.m2, s.cs
    A = np.array([
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, -1.0, 1.0],
        [-kt / m1, ks / m1, -cs / m1, cs / m1],
        [0.0, -ks / m2, cs / m2, -cs / m2],
    ])
    B = np.array([[0.0], [0.0], [-1.0 / m1], [1.0 / m2]])
    G = np.array([[-1.0], [0.0], [0.0], [0.0]])
    C = A[3:4].copy()
    D = np.array([[1.0 / m2]])
    Cz = np.vstack([C, [kt, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    Dz = np.vstack([D, [[0.0]], [[0.0]]])
    return {"A": A, "B": B, "G": G, "C": C, "D": D, "Cz": Cz, "Dz": Dz}


def _rms(Acl: np.ndarray, Bcl: np.ndarray, V: np.ndarray, Ccl: np.ndarray) -> np.ndarray:
    if np.max(np.linalg.eigvals(Acl).real) >= 0:
        return np.full(Ccl.shape[0], np.inf)
    P = sla.solve_continuous_lyapunov(Acl, -Bcl @ V @ Bcl.T)
    return np.sqrt(np.clip(np.diag(Ccl @ P @ Ccl.T), 0.0, None))


def rms_passive(s: Structure, intensity: float) -> np.ndarray:
    """RMS (body accel [m/s^2], tyre load [N], travel [m]) of the passive car (U = 0)."""
    m = quarter_car_418(s)
    return _rms(m["A"], m["G"], np.array([[intensity]]), m["Cz"])


def design_for(s: Structure, setup: GALQGSetup, intensity: float):
    """LQG of eq. 4.22-4.29 for structure s with the normalised output cost."""
    m = quarter_car_418(s)
    ref = np.asarray(setup.reference, float)
    W = np.diag(np.asarray(setup.weights) / ref**2)
    Q = m["Cz"].T @ W @ m["Cz"]
    Q = 0.5 * (Q + Q.T)          # exact symmetry (python-control checks it)
    Nc = m["Cz"].T @ W @ m["Dz"]
    R = m["Dz"].T @ W @ m["Dz"] + setup.rho
    return m, design_lqg(m["A"], m["B"], m["C"], m["D"], Q=Q, R=R, Nc=Nc, G=m["G"],
                         Q0=[[intensity]], R0=[[setup.accel_noise]])


def rms_lqg(s: Structure, setup: GALQGSetup, speed: float | None = None) -> dict[str, float]:
    """Closed-loop RMS of the LQG-controlled car at `speed` (LQG designed at that speed):
    body_accel [m/s^2], tyre_load [N], travel [m], force [N] (controllable force U)."""
    W = setup.road_intensity(speed)
    m, d = design_for(s, setup, W)
    A, B, C, G = m["A"], m["B"], m["C"], m["G"]
    Kc, Ki = d.Kc, d.Ki
    Acl = np.block([[A, -B @ Kc], [Ki @ C, A - B @ Kc - Ki @ C]])
    Bcl = np.block([[G, np.zeros((4, 1))], [np.zeros((4, 1)), Ki]])
    V = np.diag([W, setup.accel_noise])
    Ccl = np.vstack([np.hstack([m["Cz"], -m["Dz"] @ Kc]), np.hstack([np.zeros((1, 4)), -Kc])])
    r = _rms(Acl, Bcl, V, Ccl)
    return {"body_accel": float(r[0]), "tyre_load": float(r[1]), "travel": float(r[2]),
            "force": float(r[3])}


def effective_stiffness(s: Structure, setup: GALQGSetup, speed: float | None = None) -> float:
    """Spring rate the LQG closed loop realises on x2-x1 [N/m]: ks + Kc[x2-x1] (u = -Kc x^
    pushes +u on m2, so a negative gain on x2-x1 softens the suspension)."""
    _, d = design_for(s, setup, setup.road_intensity(speed))
    return float(s.ks + d.Kc[0, 1])


def simulate_lqg(structures: list[Structure], setup: GALQGSetup, speed: float | None = None, *,
                 semi_active: bool = True, umax: float = SEMI_ACTIVE_UMAX, duration: float = 100.0,
                 dt: float = 2e-3, settle: float = 5.0, seed: int = 1) -> list[dict[str, float]]:
    """Time-domain RMS of the LQG of `design_for` on each structure, all driven by the same
    road and sensor-noise samples (common random numbers, so structures compare on equal
    terms). Plant and Kalman filter are ZOH-discretised at dt and stepped as one batch
    (controllers.stepper.QuarterCarStepper, one per kind); the road velocity is white,
    piecewise constant with variance W / dt (W = `road_intensity`), the accelerometer noise
    likewise. semi_active: U = U_lqg where U_lqg (x2'-x1') < 0, else 0, clipped to |U| <= umax;
    otherwise U = U_lqg (ideal force, for checking against `rms_lqg`). The filter is fed the
    applied U. Returns per structure body_accel, tyre_load, travel, force (RMS after `settle`
    seconds) and power_max, the largest U (x2'-x1') seen [W] (<= 0 when semi-active)."""
    W = setup.road_intensity(speed)
    n = len(structures)
    Ap, Bp, Gp = np.zeros((n, 4, 4)), np.zeros((n, 4)), np.zeros((n, 4))  # plants (eq. 4.19)
    Ao, Bo, Ko = np.zeros((n, 4, 4)), np.zeros((n, 4)), np.zeros((n, 4))  # their Kalman filters
    Kc = np.zeros((n, 4))
    Cy = np.zeros((n, 4))
    Dy = np.zeros(n)
    kt = np.array([s.kt for s in structures])
    for i, s in enumerate(structures):
        m, d = design_for(s, setup, W)
        A, B, C, D, G = m["A"], m["B"], m["C"], m["D"], m["G"]
        Ap[i], Bp[i], Gp[i] = A, B[:, 0], G[:, 0]
        Ao[i], Bo[i], Ko[i] = A - d.Ki @ C, (B - d.Ki @ D)[:, 0], d.Ki[:, 0]
        Kc[i], Cy[i], Dy[i] = d.Kc[0], C[0], D[0, 0]
    plant = QuarterCarStepper(Ap, Bp, Gp, dt)    # inputs U and the road velocity w
    kalman = QuarterCarStepper(Ao, Bo, Ko, dt)   # inputs U and the measured x2''
    rng = np.random.default_rng(seed)
    steps = int(round(duration / dt))
    skip = int(round(settle / dt))
    if steps <= skip:
        raise ValueError("duration must exceed settle")
    w = rng.standard_normal(steps) * math.sqrt(W / dt)
    v = rng.standard_normal(steps) * math.sqrt(setup.accel_noise / dt)
    x, xh = plant.zero(), kalman.zero()
    sums = np.zeros((n, 4))
    pmax = np.full(n, -math.inf)
    for k in range(steps):
        u = -np.einsum("ij,ij->i", Kc, xh)
        rel = x[:, 3] - x[:, 2]
        if semi_active:
            u = np.clip(np.where(u * rel < 0.0, u, 0.0), -umax, umax)
        acc = np.einsum("ij,ij->i", Cy, x) + Dy * u
        if k >= skip:
            sums += np.column_stack([acc, kt * x[:, 0], x[:, 1], u]) ** 2
            np.maximum(pmax, u * rel, out=pmax)
        x, xh = plant.step(x, u, w[k]), kalman.step(xh, u, acc + v[k])
    rms = np.sqrt(sums / (steps - skip))
    return [{"body_accel": float(r[0]), "tyre_load": float(r[1]), "travel": float(r[2]),
             "force": float(r[3]), "power_max": float(p)} for r, p in zip(rms, pmax)]


def index_j(rms: dict[str, float], setup: GALQGSetup) -> float:
    """Eq. 4.21 with J_i = RMS_i / RMS_i,passive(initial structure)."""
    ref = np.asarray(setup.reference, float)
    Ji = np.array([rms[k] for k in OUTPUTS]) / ref
    w = np.asarray(setup.weights, float)
    return float(math.sqrt(np.sum(w * Ji**2) / np.sum(w)))


def evaluate_structure(x: tuple[float, ...], setup: GALQGSetup) -> tuple[float, dict[str, Any]]:
    """GA fitness (top level, picklable): x = (ks, kt, m1) -> (f = 1/J, info)."""
    ks, kt, m1 = x
    s = replace(setup.base, ks=ks, kt=kt, m1=m1)
    try:
        rms = rms_lqg(s, setup)
    except ValueError:
        return 0.0, {"J": math.inf}
    J = index_j(rms, setup)
    if not math.isfinite(J) or J <= 0:
        return 0.0, {"J": math.inf}
    return 1.0 / J, {"J": J, **rms}


def sensitivity(s: Structure, setup: GALQGSetup) -> dict[str, dict[str, float]]:
    """J (eq. 4.21, ideal-force LQG) with one of ks, kt, m1 at each end of its GA range and
    the others as in s: {name: {"lower": J, "upper": J, "change": J_upper / J_lower - 1}}.
    Shows which structure parameters the index depends on (ks hardly: see module doc)."""
    out = {}
    for name, (lo, hi) in setup.bounds.items():
        J = [index_j(rms_lqg(replace(s, **{name: float(v)}), setup), setup) for v in (lo, hi)]
        out[name] = {"lower": J[0], "upper": J[1], "change": J[1] / J[0] - 1.0}
    return out


def coding_for(setup: GALQGSetup, bits: tuple[int, int, int] = (12, 14, 8)) -> BinaryCoding:
    """Binary coding of (ks, kt, m1) over the chapter's bounds (resolution ~2.4 N/m, ~6 N/m,
    0.04 kg with the default bit lengths)."""
    b = setup.bounds
    return BinaryCoding((Gene("ks", *b["ks"], bits[0]), Gene("kt", *b["kt"], bits[1]),
                         Gene("m1", *b["m1"], bits[2])))


def run_ga_lqg(setup: GALQGSetup | None = None, config: GAConfig = GAConfig(), *,
               rng: np.random.Generator | int | None = None, executor: Any = None,
               progress=None) -> tuple[GAResult, GALQGSetup]:
    """Run the integrated optimisation; returns (GA result, setup with its reference)."""
    setup = (setup or GALQGSetup())
    if setup.reference is None:
        setup = setup.with_reference()
    result = run_ga(evaluate_structure, coding_for(setup), config, context=setup, rng=rng,
                    executor=executor, progress=progress)
    return result, setup


def _direction(before: float, after: float) -> str:
    return "up" if after > before else "down" if after < before else "same"


def tables(result: GAResult, setup: GALQGSetup, speeds: tuple[float, ...] = (20.0, 30.0), *,
           semi_active: bool = True, semi_seed: int = 1) -> dict[str, Any]:
    """Our Tables 4.2 and 4.3 next to the chapter's, plus J and passive references. With
    semi_active, Table 4.3 also gets the semi-active realisation of both LQGs
    (`simulate_lqg`, 100 s, road samples from semi_seed)."""
    ks, kt, m1 = result.best_x
    after = replace(setup.base, ks=float(ks), kt=float(kt), m1=float(m1))
    t42 = {
        "ours": {
            "before": {"m2": setup.base.m2, "m1": setup.base.m1, "ks": setup.base.ks, "kt": setup.base.kt},
            "after": {"m2": after.m2, "m1": after.m1, "ks": after.ks, "kt": after.kt},
        },
        "chapter": CHAPTER_TABLE_4_2,
    }
    t43: dict[str, Any] = {}
    keys = ("tyre_load", "body_accel", "travel", "force")
    for v in speeds:
        m1r = rms_lqg(after, setup, v)
        m2r = rms_lqg(setup.base, setup, v)
        pas = rms_passive(setup.base, setup.road_intensity(v))
        printed = CHAPTER_TABLE_4_3.get(float(v))
        semi = simulate_lqg([after, setup.base], setup, v, semi_active=True, seed=semi_seed) if semi_active else None
        t43[f"{v:g}"] = {
            "method1": {k: m1r[k] for k in keys},
            "method2": {k: m2r[k] for k in keys},
            "method1_semi_active": {k: semi[0][k] for k in keys} if semi else None,
            "method2_semi_active": {k: semi[1][k] for k in keys} if semi else None,
            "passive": dict(zip(OUTPUTS, map(float, pas))),
            "chapter_method1": dict(zip(("tyre_load", "body_accel", "travel"), printed["method1"])) if printed else None,
            "chapter_method2": dict(zip(("tyre_load", "body_accel", "travel"), printed["method2"])) if printed else None,
        }
    return {
        "table_4_2": t42,
        "table_4_3": t43,
        "J_after": index_j(rms_lqg(after, setup), setup),
        "J_before": index_j(rms_lqg(setup.base, setup), setup),
        "sensitivity": sensitivity(after, setup),
        "directions": {k: {"ours": _direction(getattr(setup.base, k), getattr(after, k)),
                           "chapter": _direction(CHAPTER_TABLE_4_2["before"][k], CHAPTER_TABLE_4_2["after"][k])}
                       for k in ("ks", "kt", "m1")},
        "generations": result.generations,
        "stop_reason": result.stop_reason,
        "evaluations": result.evaluations,
        "road": {"gq_n0": setup.gq_n0, "speed": setup.speed,
                 "road_velocity_psd_one_sided": road.gq_velocity_temporal(setup.speed, setup.gq_n0)},
        "lqg": {"rho": setup.rho, "accel_noise": setup.accel_noise, "cs": setup.base.cs,
                "effective_stiffness_before": effective_stiffness(setup.base, setup),
                "effective_stiffness_after": effective_stiffness(after, setup),
                "semi_active_umax": SEMI_ACTIVE_UMAX},
    }
