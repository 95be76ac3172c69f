"""Half-car active suspension, multi-objective mixed H2/H-inf output feedback by LMI
(section 4.5, eq. 4.45-4.53).

Model (eq. 4.45-4.48), 12 states
    x = [x2', theta', x2f-x1f, x2r-x1r, x1f', x1r', x1f-x0f, x1r-x0r, q1, q2, v1, v2]
from the Table 4.12 car halved (``controllers.params.HalfCarParams`` defaults: one side of
the full car), theta > 0 nose down as in ``controllers.models.half_car``; u = [i1, i2] the
servo-valve currents [A]; w = [x0f', x0r', tp] road velocities [m/s] and a pitch
("handling") torque [N m].

Servo-valve + actuator (the chapter does not print them; our choice): each corner's actuator
force v_i [N] follows the current through a second-order servo-valve response,
    v_i'' + 2 zeta w_v v_i' + w_v^2 v_i = w_v^2 k_a i_i,   q_i = v_i',
with w_v = 2 pi 15 Hz, zeta = 0.7, k_a = 1000 N/A. 15 Hz is a typical bandwidth for a
valve-controlled suspension actuator, above the 4-12.5 Hz comfort band, and it sits where the
chapter's uncertainty weight (4.49) crosses 1 (~12 Hz): the unmodelled higher-order valve
dynamics are what Delta covers. So q, v are the "velocity" and "volume" states of 4.46 up to
a scale: v is expressed as the force it produces.

Generalised plant (Figures 4.22-4.24, eq. 4.50-4.51): input multiplicative uncertainty
G = G0 (I + Delta), Delta = diag(a1, a2) Ws, |ai| <= 1 (a1 = a2 = 1 in the chapter), gives the
channel p -> q with q = Ws u, plant input u + p. z = [x2'', theta'', x2f-x1f, x2r-x1r,
x1f-x0f, x1r-x0r], z_bar = Sz W1 z, W1 = diag(W11, W12, 1, 1, 1, 1); w = Sw w_bar;
y = [x2', theta', x2f-x1f, x2r-x1r].

Choice: theta'' responds to tp without lag, and W12 is biproper, so the torque would reach
z_bar directly and ||T_zw||_2 would be infinite. The torque therefore enters through a
first-order shaping filter, tp = Sw3 w_t / (tau s + 1), tau = 1/(2 pi 2 Hz) (manoeuvres are
slow), one extra state. The plant has 12 + 1 + 4 (Ws) + 4 (W11, W12) = 21 states.

Controller synthesis (full-order output feedback from y, as the chapter's K, L, M, N): the change
of variables of Scherer, Gahinet and Chilali (IEEE TAC 42(7), 1997), solved with cvxpy +
Clarabel, in two formulations:
- `synthesize`: one Lyapunov pair (X, Y) shared by both channels (the chapter's "common X, Y"
  formulation, conservative for the mixed schemes);
- `synthesize_dilated`: the dilated (extended, slack-variable) LMIs of Apkarian, Tuan &
  Bernussou (2001) / Ebihara & Hagiwara (2004) for continuous time, with a scalar eps: each
  channel has its own closed-loop Lyapunov matrix, the slack (X, Y, controller variables) is
  shared; `synthesize_multi` line-searches eps.
Every solution is verified: the LMIs evaluated at the solution are checked by eigenvalues, the
plain (undilated) inequalities are rebuilt in closed-loop coordinates with each channel's
Lyapunov matrix, and the recovered controller's closed-loop norms are computed directly.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import control
import numpy as np
import scipy.linalg as sla

from controllers.params import HalfCarParams

__all__ = [
    "CHAPTER_NORMS",
    "ServoValve",
    "SynthesisResult",
    "generalized_plant",
    "half_car_active",
    "study",
    "synthesize",
    "synthesize_dilated",
    "synthesize_multi",
]

WS_NUM, WS_DEN = (3.0, 132.0, 5800.0), (1.0, 132.0, 17400.0)          # eq. 4.49
W11_NUM, W11_DEN = (1.0, 30.16, 1421.0), (1.0, 15.08, 1421.0)
W12_NUM, W12_DEN = (1.0, 7.54, 88.83), (1.0, 3.77, 88.83)
SZ = (0.03, 0.01, 8.0, 8.0, 0.1, 0.1)
SW = (0.05, 0.05, 1.5e4)
WEIGHT_READINGS = ("printed", "squares")
"""How Sz and Sw enter: "printed" as eq. 4.50 multiplies by them (z_bar = Sz W1 z, w = Sw w_bar,
the default); "squares" as weights on squared signals (z_bar = sqrt(Sz) W1 z, w = sqrt(Sw) w_bar),
a reading that brings the norms near the chapter's (README, "Design studies")."""


def weights(reading: str = "printed") -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(Sz, Sw) under `reading` (one of WEIGHT_READINGS)."""
    if reading == "printed":
        return SZ, SW
    if reading == "squares":
        return tuple(math.sqrt(v) for v in SZ), tuple(math.sqrt(v) for v in SW)
    raise ValueError(f"weight reading must be one of {', '.join(WEIGHT_READINGS)}, not {reading!r}")

CHAPTER_NORMS = {"scheme1": {"Tqp_inf": 0.7, "Tzw_2": 0.952}, "scheme2": {"Tqp_inf": 0.657, "Tzw_2": 0.483}}

STATES = ("x2_dot", "theta_dot", "defl_f", "defl_r", "x1f_dot", "x1r_dot", "tyre_f", "tyre_r",
          "q1", "q2", "v1", "v2")


@dataclass(frozen=True)
class ServoValve:
    """Second-order servo-valve/actuator: natural frequency [Hz], damping, gain [N/A]."""

    f_hz: float = 15.0
    zeta: float = 0.7
    gain_n_per_a: float = 1000.0


def half_car_active(params: HalfCarParams | None = None, servo: ServoValve = ServoValve(),
                    torque_tau: float = 1.0 / (2 * np.pi * 2.0)) -> dict[str, Any]:
    """Eq. 4.45-4.48 plus the torque filter state (13 states: STATES + ['tp']).

    Returns A, Bu (currents), Bw (w = [x0f', x0r', w_t] with tp = w_t / (tau s + 1)),
    Cz, Dzw, Cy and the passive-car matrices A0, Bw0 (no actuator: forces removed), and ``keep``
    (list of the passive car's state indices)."""
    p = params or HalfCarParams()
    m2, ip = p.m2, p.i_pitch
    T = np.array([[1.0, -p.a], [1.0, p.b]])      # corner body points: x2f = x2 - a theta
    ks, cs, kt, m1 = np.array([p.ksf, p.ksr]), np.array([p.csf, p.csr]), np.array([p.ktf, p.ktr]), np.array([p.m1f, p.m1r])
    n = 13
    A = np.zeros((n, n))
    Bu = np.zeros((n, 2))
    Bw = np.zeros((n, 3))
    ib, idf, iw, ie, iq, iv, it = 0, 2, 4, 6, 8, 10, 12
    # suspension force on the body at corner i (up): F_i = -ks d_i - cs d_i' + v_i,
    # d_i = x2i - x1i, d_i' = (T vb)_i - x1i'
    # F = Fd d + Fvb vb + Fx1 x1' + v
    Fd = -np.diag(ks)
    Fvb = -np.diag(cs) @ T
    Fx1 = np.diag(cs)
    Mb = np.diag([m2, ip])
    Mbi = np.linalg.inv(Mb)
    # body: Mb vb' = T' F (+ [0, tp])
    A[ib:ib + 2, idf:idf + 2] = Mbi @ T.T @ Fd
    A[ib:ib + 2, ib:ib + 2] = Mbi @ T.T @ Fvb
    A[ib:ib + 2, iw:iw + 2] = Mbi @ T.T @ Fx1
    A[ib:ib + 2, iv:iv + 2] = Mbi @ T.T
    A[ib + 1, it] = 1.0 / ip
    # deflection rates
    A[idf:idf + 2, ib:ib + 2] = T
    A[idf:idf + 2, iw:iw + 2] = -np.eye(2)
    # wheels: m1 x1'' = -kt e - F
    M1i = np.diag(1.0 / m1)
    A[iw:iw + 2, ie:ie + 2] = -M1i @ np.diag(kt)
    A[iw:iw + 2, idf:idf + 2] = -M1i @ Fd
    A[iw:iw + 2, ib:ib + 2] = -M1i @ Fvb
    A[iw:iw + 2, iw:iw + 2] = -M1i @ Fx1
    A[iw:iw + 2, iv:iv + 2] = -M1i
    # tyre deflection rates e' = x1' - x0'
    A[ie:ie + 2, iw:iw + 2] = np.eye(2)
    Bw[ie:ie + 2, 0:2] = -np.eye(2)
    # servo valves: v' = q, q' = -wv^2 v - 2 zeta wv q + wv^2 k i
    wv = 2 * np.pi * servo.f_hz
    A[iv:iv + 2, iq:iq + 2] = np.eye(2)
    A[iq:iq + 2, iv:iv + 2] = -wv**2 * np.eye(2)
    A[iq:iq + 2, iq:iq + 2] = -2 * servo.zeta * wv * np.eye(2)
    Bu[iq:iq + 2, :] = wv**2 * servo.gain_n_per_a * np.eye(2)
    # torque filter tp' = (w_t - tp) / tau
    A[it, it] = -1.0 / torque_tau
    Bw[it, 2] = 1.0 / torque_tau
    # performance outputs z = [x2'', theta'', d_f, d_r, e_f, e_r]
    Cz = np.vstack([A[ib:ib + 2], np.eye(n)[idf:idf + 2], np.eye(n)[ie:ie + 2]])
    Dzw = np.vstack([Bw[ib:ib + 2], np.zeros((4, 3))])
    Cy = np.vstack([np.eye(n)[ib:ib + 2], np.eye(n)[idf:idf + 2]])
    # passive car: the same without actuator force (v = 0)
    keep = [i for i in range(n) if i not in (iq, iq + 1, iv, iv + 1)]
    return {"A": A, "Bu": Bu, "Bw": Bw, "Cz": Cz, "Dzw": Dzw, "Cy": Cy,
            "A0": A[np.ix_(keep, keep)], "Bw0": Bw[keep], "Cz0": Cz[:, keep], "Dzw0": Dzw, "keep": keep}


def _tf_ss(num, den) -> control.StateSpace:
    return control.ss(control.tf(list(num), list(den)))


def _append(*systems):
    return control.append(*systems)


def _static(D) -> control.StateSpace:
    D = np.atleast_2d(np.asarray(D, float))
    return control.ss(np.zeros((0, 0)), np.zeros((0, D.shape[1])), np.zeros((D.shape[0], 0)), D)


@dataclass
class Plant:
    """Generalised plant partition: inputs [p (2), w_bar (3), u (2)], outputs
    [q (2), z_bar (6), y (4)] (eq. 4.51); `sys` is the StateSpace, `T` the state scaling."""

    sys: control.StateSpace
    n_p: int = 2
    n_w: int = 3
    n_u: int = 2
    n_q: int = 2
    n_z: int = 6
    n_y: int = 4
    model: dict[str, np.ndarray] = field(default_factory=dict)
    current_scale: float = 1.0        # u_physical [A] = current_scale * u_scaled
    y_scale: np.ndarray | None = None  # y_scaled = y_scale * y_physical
    sz: tuple[float, ...] = SZ         # the output and disturbance weights it was built with
    sw: tuple[float, ...] = SW

    def physical_controller(self, K: control.StateSpace) -> control.StateSpace:
        """Controller from physical y [m/s, rad/s, m, m] to currents [A]."""
        ys = np.ones(self.n_y) if self.y_scale is None else self.y_scale
        return control.ss(K.A, K.B * ys[None, :], self.current_scale * K.C,
                          self.current_scale * K.D * ys[None, :])


def generalized_plant(params: HalfCarParams | None = None, servo: ServoValve = ServoValve(),
                      delta_gain: tuple[float, float] = (1.0, 1.0), reading: str = "printed") -> Plant:
    """Eq. 4.50-4.51 as one StateSpace (state-balanced for the LMI solver); Sz, Sw as
    `weights(reading)`."""
    sz, sw = weights(reading)
    m = half_car_active(params, servo)
    n = m["A"].shape[0]
    # car with inputs [plant current (2), w_bar (3)] and outputs [z (6), y (4)]
    car = control.ss(m["A"], np.hstack([m["Bu"], m["Bw"] @ np.diag(sw)]),
                     np.vstack([m["Cz"], m["Cy"]]),
                     np.vstack([np.hstack([np.zeros((6, 2)), m["Dzw"] @ np.diag(sw)]), np.zeros((4, 5))]))
    W1 = _append(_tf_ss(W11_NUM, W11_DEN), _tf_ss(W12_NUM, W12_DEN), *[_static([[1.0]]) for _ in range(4)])
    out_w = _append(control.series(W1, _static(np.diag(sz))), _static(np.eye(4)))
    car_w = control.series(car, out_w)                        # inputs [cur, w_bar] -> [z_bar, y]
    Ws = _append(*[control.series(_tf_ss(WS_NUM, WS_DEN), _static([[g]])) for g in delta_gain])
    # inputs [p, w_bar, u]: plant current = u + p; q = Ws u
    Min = np.zeros((5, 7))
    Min[0:2, 0:2] = np.eye(2)
    Min[0:2, 5:7] = np.eye(2)
    Min[2:5, 2:5] = np.eye(3)
    car_in = control.series(_static(Min), car_w)              # 7 inputs -> 10 outputs
    Sel = np.zeros((2, 7))
    Sel[:, 5:7] = np.eye(2)
    q_sys = control.series(_static(Sel), Ws)                  # 7 inputs -> 2 outputs
    P = control.ss(np.block([[q_sys.A, np.zeros((q_sys.nstates, car_in.nstates))],
                             [np.zeros((car_in.nstates, q_sys.nstates)), car_in.A]]),
                   np.vstack([q_sys.B, car_in.B]),
                   np.block([[q_sys.C, np.zeros((2, car_in.nstates))],
                             [np.zeros((10, q_sys.nstates)), car_in.C]]),
                   np.vstack([q_sys.D, car_in.D]))
    # state coordinates: balanced realisation of the (stable) open-loop generalised plant from
    # all inputs to all outputs, which keeps the LMI variables X, Y well scaled
    from controllers.design.reduction import balanced_realization

    Pb, _ = balanced_realization(P, tol=0.0)
    if Pb.nstates != P.nstates:
        raise ValueError("generalised plant is not minimal")
    A_, B_, C_, D_ = (np.array(M, float) for M in (Pb.A, Pb.B, Pb.C, Pb.D))
    # input/output scaling that leaves every channel norm unchanged: currents p, u and the
    # uncertainty output q share one factor (q = Ws u, plant input u + p), y rows get their own
    cur = float(np.sqrt(np.abs(C_[0:2]).max() / np.abs(B_[:, 5:7]).max()))
    ysc = 1.0 / np.abs(C_[8:12]).max(axis=1)
    B_[:, 0:2] *= cur
    B_[:, 5:7] *= cur
    C_[0:2] /= cur
    C_[8:12] *= ysc[:, None]
    D_[8:12] *= ysc[:, None]
    Ps = control.ss(A_, B_, C_, D_)
    del n
    return Plant(sys=Ps, model=m, current_scale=cur, y_scale=ysc, sz=sz, sw=sw)


def _blocks(plant: Plant):
    P = plant.sys
    A, B, C, D = (np.asarray(M, float) for M in (P.A, P.B, P.C, P.D))
    ip = slice(0, plant.n_p)
    iw = slice(plant.n_p, plant.n_p + plant.n_w)
    iu = slice(plant.n_p + plant.n_w, P.ninputs)
    oq = slice(0, plant.n_q)
    oz = slice(plant.n_q, plant.n_q + plant.n_z)
    oy = slice(plant.n_q + plant.n_z, P.noutputs)
    return A, B, C, D, ip, iw, iu, oq, oz, oy


SCHEMES = ("hinf", "h2", "scheme1", "scheme2")


def _control_blocks(plant: Plant, scheme: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B2 (u) and C2 (y) of the generalized plant, after the checks both LMI syntheses
    make: a known scheme, and D22 = 0."""
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; known: {', '.join(SCHEMES)}")
    A, B, C, D, _ip, _iw, iu, _oq, _oz, oy = _blocks(plant)
    if np.any(np.abs(D[oy, iu]) > 0):
        raise ValueError("synthesis assumes D22 = 0")
    return A, B[:, iu], C[oy]


@dataclass
class SynthesisResult:
    """A solved scheme: controller K (y -> u, u = K y), LMI bounds, measured norms and the
    minimum eigenvalue margins of the LMIs evaluated at the solution (all must be > 0)."""

    scheme: str
    K: control.StateSpace
    bound_hinf: float | None
    bound_h2: float | None
    Tqp_inf: float
    Tzw_2: float
    Tall_inf: float
    lmi_margins: dict[str, float]
    closed_loop_margins: dict[str, float]
    status: str
    extra: dict[str, Any] = field(default_factory=dict)


def closed_loop(plant: Plant, K: control.StateSpace) -> control.StateSpace:
    """F_l(P, K): inputs [p, w_bar], outputs [q, z_bar]."""
    return plant.sys.lft(K, nu=plant.n_u, ny=plant.n_y)


def h2_norm(sys: control.StateSpace) -> float:
    """H2 norm of a stable, strictly proper system (inf if D != 0 or unstable)."""
    if np.any(np.abs(sys.D) > 1e-12) or np.max(np.linalg.eigvals(sys.A).real) >= 0:
        return float("inf")
    Wc = sla.solve_continuous_lyapunov(sys.A, -sys.B @ sys.B.T)
    return float(np.sqrt(max(np.trace(sys.C @ Wc @ sys.C.T), 0.0)))


def hinf_norm(sys: control.StateSpace) -> float:
    """H-inf norm of a stable system (inf when unstable)."""
    from controllers.design.reduction import hinf_norm as _linf

    if sys.nstates and np.max(np.linalg.eigvals(sys.A).real) >= 0:
        return float("inf")
    return _linf(sys)


def _channels(plant: Plant, scheme: str, rho_u: float) -> dict[str, tuple]:
    """The channels a scheme bounds, name -> (B1, C1, D11, D12, D21) of the generalized plant:
    'hinf_all' the joint [p; w_bar] -> [q; z_bar] (hinf), 'hinf_qp' p -> q (schemes I, II),
    'h2' w_bar -> z_bar, with rho_u u appended to z for 'h2' alone (see `synthesize`)."""
    A, B, C, D, ip, iw, iu, oq, oz, oy = _blocks(plant)
    n, nu = A.shape[0], B[:, iu].shape[1]
    B_p, B_w = B[:, ip], B[:, iw]
    C_q, C_z = C[oq], C[oz]
    out: dict[str, tuple] = {}
    if scheme == "hinf":
        # the joint channel in physical current units (the current scaling of the plant
        # leaves only the separate channels unchanged)
        cs = plant.current_scale
        out["hinf_all"] = (np.hstack([B_p / cs, B_w]), np.vstack([C_q * cs, C_z]),
                           np.block([[D[oq, ip], cs * D[oq, iw]], [D[oz, ip] / cs, D[oz, iw]]]),
                           np.vstack([cs * D[oq, iu], D[oz, iu]]), np.hstack([D[oy, ip] / cs, D[oy, iw]]))
    if scheme in ("scheme1", "scheme2"):
        out["hinf_qp"] = (B_p, C_q, D[oq, ip], D[oq, iu], D[oy, ip])
    if scheme in ("h2", "scheme1", "scheme2"):
        C1, D12 = C_z, D[oz, iu]
        if scheme == "h2":
            C1 = np.vstack([C_z, np.zeros((nu, n))])
            D12 = np.vstack([D12, rho_u * np.eye(nu)])
        D11 = np.vstack([D[oz, iw], np.zeros((C1.shape[0] - plant.n_z, plant.n_w))])
        out["h2"] = (B_w, C1, D11, D12, D[oy, iw])
    return out


def _solve(prob, **options) -> None:
    """Solve with Clarabel. cvxpy's "Solution may be inaccurate" warning is dropped: the status
    ("optimal_inaccurate") goes into the result, and every solution is checked by the
    eigenvalues of its LMIs and by its closed-loop norms anyway."""
    import cvxpy as cp

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
        prob.solve(solver=cp.CLARABEL, **options)


def _solved(v) -> np.ndarray:
    """The value of a cvxpy variable of a solved problem (None only when the solve failed)."""
    value = v.value
    if value is None:
        raise ValueError(f"the LMI variable {v.name()} has no value: the problem was not solved")
    return np.asarray(value)


def _mu(res: SynthesisResult) -> float:
    """mu = gamma^2, the solved H-inf bound squared, of a result that solved an H-inf LMI."""
    if res.bound_hinf is None:
        raise ValueError(f"{res.scheme}: an H-inf LMI was solved without its bound")
    return res.bound_hinf**2


def _scheme_goal(scheme: str, mu, nu2, gamma0: float, m1: float, n1: float | None, a: float, b: float):
    """(objective, bound constraints) of a scheme on mu = ||.||_inf^2 and nu2 = ||.||_2^2."""
    objective = {"hinf": mu, "h2": nu2, "scheme1": nu2}.get(scheme, a * mu + b * nu2)
    bounds = []
    if scheme == "scheme1":
        bounds.append(mu <= gamma0**2)
    if scheme == "scheme2":
        bounds.append(mu <= m1**2)
        if n1 is not None:
            bounds.append(nu2 <= n1**2)
    return objective, bounds


def synthesize(plant: Plant, scheme: str, *, gamma0: float = 0.7, m1: float = 1.0, n1: float | None = 1.0,
               a: float = 0.5, b: float = 0.5, rho_u: float = 0.01, eps: float = 1e-6,
               backoff: float | None = None) -> SynthesisResult:
    """Solve one scheme by LMI (cvxpy + Clarabel) and verify it.

    scheme: 'hinf'   min gamma, ||T_[q;z_bar][p;w_bar]||_inf < gamma        (the chapter's ass1)
            'h2'     min ||T_[z_bar; rho_u u] w_bar||_2 (u penalised: the z_bar channel alone
                     leaves the currents free and the optimum at infinite gain)     (ass2)
            'scheme1' ||T_qp||_inf < gamma0 (0.7), min ||T_zbar w_bar||_2        (ass3)
            'scheme2' ||T_qp||_inf < m1, ||T_zw||_2 < n1, min a ||T_qp||^2 + b ||T_zw||_2^2
    Strict inequalities are written >> eps I with eps above Clarabel's tolerance; after the
    optimum the problem is re-solved with the objective relaxed by `backoff` while keeping
    [X I; I Y] well conditioned, which makes the controller recovery numerically sound.
    """
    import cvxpy as cp

    A, B2, C2 = _control_blocks(plant, scheme)
    n, nu, ny = A.shape[0], B2.shape[1], C2.shape[0]
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, n), symmetric=True)
    Ah = cp.Variable((n, n))
    Bh = cp.Variable((n, ny))
    Ch = cp.Variable((nu, n))
    Dh = cp.Variable((nu, ny))
    I = np.eye(n)  # noqa: E741  (the identity of the chapter's LMIs)
    cons = [cp.bmat([[X, I], [I, Y]]) >> eps * np.eye(2 * n)]

    def sym(M):
        return 0.5 * (M + M.T)

    def hinf_lmi(B1, C1, D11, D12, D21, mu):
        """||T||_inf^2 < mu (bounded-real lemma, SGC97 change of variables)."""
        nw, nz = B1.shape[1], C1.shape[0]
        AA = A @ X + B2 @ Ch
        M11 = AA + AA.T
        M21 = Ah + (A + B2 @ Dh @ C2).T
        YY = Y @ A + Bh @ C2
        M22 = YY + YY.T
        M31 = (B1 + B2 @ Dh @ D21).T
        M32 = (Y @ B1 + Bh @ D21).T
        M41 = C1 @ X + D12 @ Ch
        M42 = C1 + D12 @ Dh @ C2
        M43 = D11 + D12 @ Dh @ D21
        L = cp.bmat([[M11, M21.T, M31.T, M41.T],
                     [M21, M22, M32.T, M42.T],
                     [M31, M32, -np.eye(nw), M43.T],
                     [M41, M42, M43, -mu * np.eye(nz)]])
        return L

    def h2_lmis(B1, C1, D12, D21, Qv):
        nw = B1.shape[1]
        AA = A @ X + B2 @ Ch
        M21 = Ah + (A + B2 @ Dh @ C2).T
        YY = Y @ A + Bh @ C2
        L1 = cp.bmat([[AA + AA.T, M21.T, B1 + B2 @ Dh @ D21],
                      [M21, YY + YY.T, Y @ B1 + Bh @ D21],
                      [(B1 + B2 @ Dh @ D21).T, (Y @ B1 + Bh @ D21).T, -np.eye(nw)]])
        L2 = cp.bmat([[X, I, (C1 @ X + D12 @ Ch).T],
                      [I, Y, (C1 + D12 @ Dh @ C2).T],
                      [C1 @ X + D12 @ Ch, C1 + D12 @ Dh @ C2, Qv]])
        return L1, L2

    lmis: dict[str, Any] = {}
    mu = cp.Variable(nonneg=True)     # ||.||_inf^2 bound
    nu2 = cp.Variable(nonneg=True)    # ||.||_2^2 bound
    for name, (B1, C1, D11, D12, D21) in _channels(plant, scheme, rho_u).items():
        if name != "h2":
            lmis[name] = hinf_lmi(B1, C1, D11, D12, D21, mu)
            continue
        Qv = cp.Variable((C1.shape[0], C1.shape[0]), symmetric=True)
        lmis["h2_a"], lmis["h2_b"] = h2_lmis(B1, C1, D12, D21, Qv)
        cons.append(cp.trace(Qv) <= nu2)
        cons.append(D11 + D12 @ Dh @ D21 == 0)
    objective, bounds = _scheme_goal(scheme, mu, nu2, gamma0, m1, n1, a, b)
    cons += bounds
    for name, L in lmis.items():
        k = L.shape[0]
        if name == "h2_b":
            cons.append(sym(L) >> eps * np.eye(k))
        else:
            cons.append(sym(L) << -eps * np.eye(k))
    prob = cp.Problem(cp.Minimize(objective), cons)
    try:
        _solve(prob)
    except cp.error.SolverError:
        raise ValueError(f"LMIs of {scheme} not solved: Clarabel stopped on a numerical failure, which "
                         "proves neither feasibility nor infeasibility (no result for this scheme); try the "
                         "squares reading (--weights squares, better scaled), a looser scheme I bound "
                         "(--gamma0), or the dilated LMIs (--dilated-eps 0.01)") from None
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise ValueError(f"LMIs of {scheme} infeasible ({prob.status})")
    opt = float(prob.value)
    status = prob.status
    if backoff:
        # re-solve near the optimum with a well-conditioned (X, Y) pair
        t = cp.Variable(nonneg=True)
        cons2 = [*cons, objective <= backoff * opt + 1e-9,
                 cp.bmat([[X, I], [I, Y]]) >> t * np.eye(2 * n), t <= 1.0]
        prob2 = cp.Problem(cp.Maximize(t), cons2)
        try:
            _solve(prob2)
            status2 = prob2.status
        except cp.error.SolverError:
            status2 = "failed"
        if status2 in ("optimal", "optimal_inaccurate"):
            # the first solve fixed the optimum and so the certified bound: keep the worse status
            status = "optimal_inaccurate" if "optimal_inaccurate" in (status, status2) else "optimal"
        else:
            _solve(prob)
            status = prob.status
    # LMI margins evaluated at the solution (eigenvalue check of the solved inequalities)
    margins = {}
    for name, L in lmis.items():
        Lv = np.asarray(L.value, float)
        Lv = 0.5 * (Lv + Lv.T)
        ev = np.linalg.eigvalsh(Lv)
        scale = max(1.0, float(np.abs(ev).max()))
        margins[name] = (float(ev.min()) if name == "h2_b" else float(-ev.max())) / scale
    Xs, Ys = _solved(X), _solved(Y)
    XY = np.block([[Xs, I], [I, Ys]])
    margins["XY"] = float(np.linalg.eigvalsh(0.5 * (XY + XY.T)).min())
    K = _recover(A, B2, C2, Xs, Ys, Ah.value, Bh.value, Ch.value, Dh.value)
    CL = closed_loop(plant, K)
    npq, npw = plant.n_p, plant.n_w
    Tqp = CL[0:plant.n_q, 0:npq]
    Tzw = CL[plant.n_q:, npq:npq + npw]
    res = SynthesisResult(
        scheme=scheme, K=K,
        bound_hinf=float(np.sqrt(mu.value)) if mu.value is not None and ("hinf_all" in lmis or "hinf_qp" in lmis) else None,
        bound_h2=float(np.sqrt(nu2.value)) if nu2.value is not None and "h2_a" in lmis else None,
        Tqp_inf=hinf_norm(Tqp), Tzw_2=h2_norm(Tzw), Tall_inf=hinf_norm(_physical_joint(plant, CL)),
        lmi_margins=margins, closed_loop_margins={}, status=str(status),
        extra={"objective": opt, "plant_order": n, "controller_order": K.nstates,
               "X_eig": (float(np.linalg.eigvalsh(Xs).min()), float(np.linalg.eigvalsh(Xs).max())),
               "Y_eig": (float(np.linalg.eigvalsh(Ys).min()), float(np.linalg.eigvalsh(Ys).max()))})
    res.closed_loop_margins = closed_loop_lmi_margins(plant, K, res, lmis, Xs, Ys)
    return res


def _physical_joint(plant: Plant, CL: control.StateSpace) -> control.StateSpace:
    """Closed loop [p; w_bar] -> [q; z_bar] with p and q in physical current units."""
    cs = plant.current_scale
    si = np.diag([1 / cs] * plant.n_p + [1.0] * plant.n_w)
    so = np.diag([cs] * plant.n_q + [1.0] * plant.n_z)
    return control.ss(CL.A, CL.B @ si, so @ CL.C, so @ CL.D @ si)


def _recover(A, B2, C2, X, Y, Ah, Bh, Ch, Dh) -> control.StateSpace:
    """Controller from the SGC97 variables: M N' = I - X Y (M = I)."""
    n = A.shape[0]
    M = np.eye(n)
    N = (np.eye(n) - X @ Y).T                                # M N' = I - X Y
    Dk = Dh
    Ck = np.linalg.solve(M, (Ch - Dk @ C2 @ X).T).T           # Ck M' = Ch - Dk C2 X
    Bk = np.linalg.solve(N, Bh - Y @ B2 @ Dk)
    inner = Ah - N @ Bk @ C2 @ X - Y @ B2 @ Ck @ M.T - Y @ (A + B2 @ Dk @ C2) @ X
    Ak = np.linalg.solve(N, np.linalg.solve(M, inner.T).T)
    return control.ss(Ak, Bk, Ck, Dk)


def closed_loop_lmi_margins(plant: Plant, K: control.StateSpace, res: SynthesisResult, lmis, X, Y) -> dict[str, float]:
    """Check, in closed-loop coordinates, that P = [[Y, N], [N', *]] (from the solved X, Y)
    satisfies the bounded-real / H2 inequalities with the solved bounds: min eigenvalue
    margins (> 0 means satisfied). Independent of the change of variables."""
    n = X.shape[0]
    N = (np.eye(n) - X @ Y).T
    # P from Pi2 = P Pi1 with Pi1 = [[X, I], [M', 0]], Pi2 = [[I, Y], [0, N']] (M = I)
    Pi1 = np.block([[X, np.eye(n)], [np.eye(n), np.zeros((n, n))]])
    Pi2 = np.block([[np.eye(n), Y], [np.zeros((n, n)), N.T]])
    P = Pi2 @ np.linalg.inv(Pi1)
    P = 0.5 * (P + P.T)
    CL = closed_loop(plant, K)
    Acl, Bcl, Ccl, Dcl = (np.asarray(M, float) for M in (CL.A, CL.B, CL.C, CL.D))
    nq, npp, nw = plant.n_q, plant.n_p, plant.n_w
    out: dict[str, float] = {}

    def rel(L, sign=-1.0):
        ev = np.linalg.eigvalsh(0.5 * (L + L.T))
        worst = -ev.max() if sign < 0 else ev.min()
        return float(worst / max(1.0, np.abs(ev).max()))

    def brl(Bc, Cc, Dc, mu):
        L = np.block([[Acl.T @ P + P @ Acl, P @ Bc, Cc.T],
                      [Bc.T @ P, -np.eye(Bc.shape[1]), Dc.T],
                      [Cc, Dc, -mu * np.eye(Cc.shape[0])]])
        return rel(L)

    out["P"] = rel(P, +1.0)
    if "hinf_all" in lmis:
        joint = _physical_joint(plant, CL)
        out["hinf_all"] = brl(np.asarray(joint.B), np.asarray(joint.C), np.asarray(joint.D), _mu(res))
    if "hinf_qp" in lmis:
        out["hinf_qp"] = brl(Bcl[:, :npp], Ccl[:nq], Dcl[:nq, :npp], _mu(res))
    if "h2_a" in lmis:
        Bw = Bcl[:, npp:npp + nw]
        out["h2_lyap"] = rel(Acl.T @ P + P @ Acl + P @ Bw @ Bw.T @ P)
    return out


# ---------------------------------------------------------------------------------------------
# Multi-Lyapunov (dilated / slack-variable) formulation
# ---------------------------------------------------------------------------------------------
#
# Analysis lemma (continuous time, the "extended" LMI of Apkarian, Tuan & Bernussou, IEEE TAC
# 46(12) 2001, Ebihara & Hagiwara, Automatica 40(11) 2004, with a scalar eps as in both): for
# Phi(P) = R + He(E P Acal) with Acal = [A_cl, B_cl, 0] and E = [I; 0; 0] (the bounded-real and
# the H2 inequalities are of this form), and any eps > 0,
#     [[R + He(Acal' G E'),  E P - E G' + eps Acal' G],
#      [      *           ,  -eps (G + G')          ]] < 0     ==>     Phi(P) < 0
# ([I, Acal'] times the left side times its transpose is Phi(P)), and conversely Phi(P) < 0
# gives the left side with G = P for eps small enough. The slack G is shared by the channels and
# each channel keeps its own closed-loop Lyapunov matrix P_i. Restricting G so that
# G Pi1 = Pi2 (Pi1 = [[X, I], [M', 0]], Pi2 = [[I, Y], [0, N']], M N' = I - X'Y; X, Y general
# square matrices) and applying the congruence diag(Pi1, I, Pi1) makes every product of G with
# the closed loop affine in the controller variables of the SGC97 change of variables:
#     Pi2' A_cl Pi1 = [[A X + B2 Ch, A + B2 Dh C2], [Ah, Yv A + Bh C2]]    (Yv = Y')
#     Pi2' B_cl     = [[B1 + B2 Dh D21], [Yv B1 + Bh D21]],  C_cl Pi1 = [C1 X + D12 Ch, C1 + D12 Dh C2]
#     Pi2' Pi1      = S = [[X, I], [I, Yv]],   Pi1' P_i Pi1 = Pt_i (a free symmetric matrix).
# The common-Lyapunov solution (symmetric X, Y, G = the shared P) satisfies these LMIs for eps
# small enough, so a line search over eps is no more conservative than the shared (X, Y); with
# eps > 0 each channel's own Lyapunov matrix makes it less so.


def _dilated_lmi(A2, B2c, C2c, D2c, Sv, Pt, eps, mu):
    """The dilated inequality in the new variables (all cvxpy expressions):
    A2 = Pi2' A_cl Pi1 (2n x 2n), B2c = Pi2' B_cl, C2c = C_cl Pi1, D2c = D_cl, Sv = Pi2' Pi1.
    Bounded-real (mu = gamma^2) when C2c is given, the H2 Gramian inequality when C2c is None."""
    import cvxpy as cp

    nn = A2.shape[0]
    nw = B2c.shape[1]
    if C2c is None:
        big = cp.bmat([[A2 + A2.T, B2c], [B2c.T, -np.eye(nw)]])
        side = cp.bmat([[Pt - Sv + eps * A2.T], [eps * B2c.T]])
    else:
        nz = C2c.shape[0]
        big = cp.bmat([[A2 + A2.T, B2c, C2c.T],
                       [B2c.T, -np.eye(nw), D2c.T],
                       [C2c, D2c, -mu * np.eye(nz)]])
        side = cp.bmat([[Pt - Sv + eps * A2.T], [eps * B2c.T], [np.zeros((nz, nn))]])
    return cp.bmat([[big, side], [side.T, -eps * (Sv + Sv.T)]])


def synthesize_dilated(plant: Plant, scheme: str, *, eps: float, gamma0: float = 0.7, m1: float = 1.0,
                       n1: float | None = 1.0, a: float = 0.5, b: float = 0.5, rho_u: float = 0.01,
                       margin: float = 1e-6, solver_eps: float = 1e-7) -> SynthesisResult:
    """Mixed scheme by the dilated LMIs (one Lyapunov matrix per channel, shared slack), for
    one fixed eps. Same schemes, meanings and verification as `synthesize`."""
    import cvxpy as cp

    A, B2, C2 = _control_blocks(plant, scheme)
    if not eps > 0:
        raise ValueError("eps must be > 0")
    n, nu, ny = A.shape[0], B2.shape[1], C2.shape[0]
    X = cp.Variable((n, n))
    Yv = cp.Variable((n, n))
    Ah = cp.Variable((n, n))
    Bh = cp.Variable((n, ny))
    Ch = cp.Variable((nu, n))
    Dh = cp.Variable((nu, ny))
    I = np.eye(n)  # noqa: E741  (the identity of the chapter's LMIs)
    Sv = cp.bmat([[X, I], [I, Yv]])
    A2 = cp.bmat([[A @ X + B2 @ Ch, A + B2 @ Dh @ C2], [Ah, Yv @ A + Bh @ C2]])

    def chan(B1, C1, D11, D12, D21) -> tuple[Any, Any, Any]:  # (B2c, C2c, D2c) of one channel
        B2c = cp.bmat([[B1 + B2 @ Dh @ D21], [Yv @ B1 + Bh @ D21]])
        C2c = None if C1 is None else cp.hstack([C1 @ X + D12 @ Ch, C1 + D12 @ Dh @ C2])
        D2c = None if D11 is None else D11 + D12 @ Dh @ D21
        return B2c, C2c, D2c

    def sym(M):
        return 0.5 * (M + M.T)

    cons = []
    lmis: dict[str, Any] = {}          # name -> (expression, sign): sign -1 means "< 0"
    Pts: dict[str, Any] = {}
    mu = cp.Variable(nonneg=True)
    nu2 = cp.Variable(nonneg=True)
    for name, (B1, C1, D11, D12, D21) in _channels(plant, scheme, rho_u).items():
        Pt = Pts[name] = cp.Variable((2 * n, 2 * n), symmetric=True)
        if name != "h2":
            lmis[name] = (_dilated_lmi(A2, *chan(B1, C1, D11, D12, D21), Sv, Pt, eps, mu), -1)
            continue
        B2c, C2c, _ = chan(B1, C1, None, D12, D21)
        lmis["h2_a"] = (_dilated_lmi(A2, B2c, None, None, Sv, Pt, eps, None), -1)
        Qv = cp.Variable((C1.shape[0], C1.shape[0]), symmetric=True)
        lmis["h2_b"] = (cp.bmat([[Pt, C2c.T], [C2c, Qv]]), +1)
        cons.append(cp.trace(Qv) <= nu2)
        cons.append(D11 + D12 @ Dh @ D21 == 0)
    for name, Pt in Pts.items():
        lmis["P_" + name] = (Pt, +1)
    objective, bounds = _scheme_goal(scheme, mu, nu2, gamma0, m1, n1, a, b)
    cons += bounds
    for L, sign in lmis.values():
        k = L.shape[0]
        cons.append(sym(L) >> margin * np.eye(k) if sign > 0 else sym(L) << -margin * np.eye(k))
    prob = cp.Problem(cp.Minimize(objective), cons)
    try:
        _solve(prob, tol_gap_abs=solver_eps, tol_gap_rel=solver_eps)
    except cp.error.SolverError:
        raise ValueError(f"dilated LMIs of {scheme} not solved at eps {eps:g}: Clarabel stopped on a "
                         "numerical failure, which proves neither feasibility nor infeasibility; try a larger "
                         "--dilated-eps (e.g. 10x) or --weights squares") from None
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise ValueError(f"dilated LMIs of {scheme} infeasible at eps {eps:g} ({prob.status})")
    margins = {}
    for name, (L, sign) in lmis.items():
        Lv = np.asarray(L.value, float)
        ev = np.linalg.eigvalsh(0.5 * (Lv + Lv.T))
        scale = max(1.0, float(np.abs(ev).max()))
        margins[name] = (float(ev.min()) if sign > 0 else float(-ev.max())) / scale
    Xv, Yvv = np.asarray(X.value), np.asarray(Yv.value)
    K = _recover_general(A, B2, C2, Xv, Yvv, Ah.value, Bh.value, Ch.value, Dh.value)
    CL = closed_loop(plant, K)
    Tqp = CL[0:plant.n_q, 0:plant.n_p]
    Tzw = CL[plant.n_q:, plant.n_p:plant.n_p + plant.n_w]
    has_inf = "hinf_all" in lmis or "hinf_qp" in lmis
    res = SynthesisResult(
        scheme=scheme, K=K,
        bound_hinf=float(np.sqrt(_solved(mu))) if has_inf else None,
        bound_h2=float(np.sqrt(_solved(nu2))) if "h2_a" in lmis else None,
        Tqp_inf=hinf_norm(Tqp), Tzw_2=h2_norm(Tzw), Tall_inf=hinf_norm(_physical_joint(plant, CL)),
        lmi_margins=margins, closed_loop_margins={}, status=str(prob.status),
        extra={"objective": float(prob.value), "eps": eps, "formulation": "dilated",
               "plant_order": n, "controller_order": K.nstates})
    # independent check: the closed-loop Lyapunov matrix of each channel, P_i = Pi1^-T Pt_i Pi1^-1,
    # must satisfy the plain (undilated) bounded-real / H2 inequality of its channel
    Pi1 = np.block([[Xv, I], [I, np.zeros((n, n))]])            # M = I
    Pinv = np.linalg.inv(Pi1)
    Ps = {k: Pinv.T @ np.asarray(v.value) @ Pinv for k, v in Pts.items()}
    res.closed_loop_margins = _closed_loop_checks(plant, CL, res, Ps)
    res.extra["lyapunov_distinct"] = _lyap_distance(Ps)
    return res


def _lyap_distance(Ps: dict[str, np.ndarray]) -> float | None:
    """Relative distance between the channels' Lyapunov matrices (0: one shared matrix)."""
    if len(Ps) < 2:
        return None
    a, b = list(Ps.values())[:2]
    return float(np.linalg.norm(a / np.linalg.norm(a) - b / np.linalg.norm(b)))


def _recover_general(A, B2, C2, X, Yv, Ah, Bh, Ch, Dh) -> control.StateSpace:
    """Controller from the change of variables with general (non-symmetric) X and Yv = Y':
    M = I, N = I - Yv X (M N' = I - X' Y)."""
    n = A.shape[0]
    N = np.eye(n) - Yv @ X
    Dk = np.asarray(Dh)
    Ck = np.asarray(Ch) - Dk @ C2 @ X
    Bk = np.linalg.solve(N, np.asarray(Bh) - Yv @ B2 @ Dk)
    inner = np.asarray(Ah) - N @ Bk @ C2 @ X - Yv @ B2 @ Ck - Yv @ (A + B2 @ Dk @ C2) @ X
    Ak = np.linalg.solve(N, inner)
    return control.ss(Ak, Bk, Ck, Dk)


def _closed_loop_checks(plant: Plant, CL: control.StateSpace, res: SynthesisResult,
                        Ps: dict[str, np.ndarray]) -> dict[str, float]:
    """Relative eigenvalue margins (> 0: holds) of the undilated inequalities, each with its
    own closed-loop Lyapunov matrix: P_i > 0, bounded-real lemma at the solved bound, and the H2
    Gramian inequality A'P + P A + P Bw Bw' P < 0 (trace bound checked through the norms)."""
    Acl, Bcl, Ccl, Dcl = (np.asarray(M, float) for M in (CL.A, CL.B, CL.C, CL.D))
    nq, npp, nw = plant.n_q, plant.n_p, plant.n_w

    def rel(L, sign=-1.0):
        ev = np.linalg.eigvalsh(0.5 * (L + L.T))
        worst = -ev.max() if sign < 0 else ev.min()
        return float(worst / max(1.0, np.abs(ev).max()))

    def brl(P, Bc, Cc, Dc, mu):
        return rel(np.block([[Acl.T @ P + P @ Acl, P @ Bc, Cc.T],
                             [Bc.T @ P, -np.eye(Bc.shape[1]), Dc.T],
                             [Cc, Dc, -mu * np.eye(Cc.shape[0])]]))

    out = {}
    for k, P in Ps.items():
        P = 0.5 * (P + P.T)
        out["P_" + k] = rel(P, +1.0)
        if k == "hinf_all":
            j = _physical_joint(plant, CL)
            out[k] = brl(P, np.asarray(j.B), np.asarray(j.C), np.asarray(j.D), _mu(res))
        elif k == "hinf_qp":
            out[k] = brl(P, Bcl[:, :npp], Ccl[:nq], Dcl[:nq, :npp], _mu(res))
        elif k == "h2":
            Bw = Bcl[:, npp:npp + nw]
            out["h2_lyap"] = rel(Acl.T @ P + P @ Acl + P @ Bw @ Bw.T @ P)
    return out


def synthesize_multi(plant: Plant, scheme: str, *, eps_grid=(1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1),
                     refine: int = 4, progress=None, **kw) -> SynthesisResult:
    """Line search over the dilation scalar eps (log grid, then golden-section steps on log eps
    around the best grid point); returns the best verified solution. Infeasible points are
    skipped; ValueError when none is feasible."""
    tried: dict[float, SynthesisResult | None] = {}

    def attempt(e):
        if e in tried:
            return tried[e]
        try:
            r = synthesize_dilated(plant, scheme, eps=e, **kw)
            ok = np.isfinite(r.Tqp_inf) and np.isfinite(r.Tzw_2)
            tried[e] = r if ok else None
        except ValueError:
            tried[e] = None
        if progress:
            r = tried[e]
            progress(f"  {scheme} eps {e:.3g}: " + ("infeasible" if r is None else f"objective {r.extra['objective']:.5g}"))
        return tried[e]

    for e in eps_grid:
        attempt(float(e))
    feas = {e: r for e, r in tried.items() if r is not None}
    if not feas:
        raise ValueError(f"dilated LMIs of {scheme} infeasible for every eps in {list(eps_grid)}")
    grid = sorted(float(e) for e in eps_grid)
    best = min(feas, key=lambda e: feas[e].extra["objective"])
    i = grid.index(best)
    lo, hi = np.log(grid[max(i - 1, 0)]), np.log(grid[min(i + 1, len(grid) - 1)])
    g = (np.sqrt(5) - 1) / 2
    for _ in range(refine if hi > lo else 0):
        c1, c2 = hi - g * (hi - lo), lo + g * (hi - lo)
        r1, r2 = attempt(float(np.exp(c1))), attempt(float(np.exp(c2)))
        f1 = r1.extra["objective"] if r1 else np.inf
        f2 = r2.extra["objective"] if r2 else np.inf
        if f1 <= f2:
            hi = c2
        else:
            lo = c1
    feas = {e: r for e, r in tried.items() if r is not None}
    best = min(feas, key=lambda e: feas[e].extra["objective"])
    r = feas[best]
    r.extra["eps_tried"] = {f"{e:.4g}": (None if v is None else v.extra["objective"]) for e, v in sorted(tried.items())}
    return r


def passive_norms(plant: Plant) -> dict[str, Any]:
    """||T_zbar w_bar||_2 of the passive car (no actuator, same weights) as "Tzw_2", and per
    input as "Tzw_2_by_input" (input name -> norm)."""
    m = plant.model
    car = control.ss(m["A0"], m["Bw0"] @ np.diag(plant.sw), m["Cz0"], m["Dzw0"] @ np.diag(plant.sw))
    W1 = _append(_tf_ss(W11_NUM, W11_DEN), _tf_ss(W12_NUM, W12_DEN), *[_static([[1.0]]) for _ in range(4)])
    zbar = control.series(car, control.series(W1, _static(np.diag(plant.sz))))
    # per disturbance input: with the printed weights the pitch torque (Sw3 = 1.5e4 N m)
    # carries almost all of it
    by_input = {k: h2_norm(zbar[:, j]) for j, k in enumerate(("x0f_dot", "x0r_dot", "tp"))}
    return {"Tzw_2": h2_norm(zbar), "Tzw_2_by_input": by_input}


def _row(r: SynthesisResult, relaxed, chapter_key: str) -> dict[str, Any]:
    return {"Tqp_inf": r.Tqp_inf, "Tzw_2": r.Tzw_2, "Tall_inf": r.Tall_inf,
            "bound_hinf": r.bound_hinf, "bound_h2": r.bound_h2, "lmi_margin_min": min(r.lmi_margins.values()),
            "closed_loop_margin_min": min(r.closed_loop_margins.values()), "status": r.status,
            "controller_order": r.K.nstates, "relaxed": relaxed,
            "formulation": r.extra.get("formulation", "common"), "eps": r.extra.get("eps"),
            "chapter": CHAPTER_NORMS.get(chapter_key)}


def _solve_relaxing_n1(solve, scheme: str, kw: dict, label: str, progress):
    """``solve(**kw)``; for scheme II, whose chapter bound n1 = 1 may be infeasible, say so and
    solve again without n1. The note also says whether the controller so found still meets
    m1 and n1 by its achieved norms (the LMI bounds are only certificates, looser than them).
    Returns (result, the relaxation note or None)."""
    try:
        return solve(**kw), None
    except ValueError as exc:
        if scheme != "scheme2":
            raise
        m1, n1 = kw.get("m1", 1.0), kw.get("n1", 1.0)
        r = solve(**{**kw, "n1": None})
        if r.Tqp_inf < m1 and r.Tzw_2 < n1:
            achieved = (f"its controller still meets both by its achieved norms "
                        f"(||Tqp||_inf {r.Tqp_inf:.3f} < {m1:g}, ||Tzw||_2 {r.Tzw_2:.3f} < {n1:g})")
        else:
            achieved = (f"its controller's achieved norms ||Tqp||_inf {r.Tqp_inf:.3f}, ||Tzw||_2 "
                        f"{r.Tzw_2:.3f} do not meet m1 = {m1:g}, n1 = {n1:g}")
        relaxed = (f"no solution with m1 = {m1:g}, n1 = {n1:g} ({exc}); solved without the n1 bound; {achieved}. "
                   f"Scheme I at gamma0 = {m1:g} (`--schemes scheme1 --gamma0 {m1:g}`, other options the same) "
                   f"gives the smallest certified ||Tzw||_2 under ||Tqp||_inf <= {m1:g}")
        if progress:
            progress(f"{label}: {relaxed}")
        return r, relaxed


def study(params: HalfCarParams | None = None, servo: ServoValve = ServoValve(),
          schemes=("hinf", "h2", "scheme1", "scheme2"), progress=None, dilated_eps: float | None = None,
          reading: str = "printed", **kw) -> dict[str, Any]:
    """All four designs and the table of norms next to the chapter's.

    dilated_eps: also solve the mixed schemes I and II by the multi-Lyapunov (dilated) LMIs at
    this eps (rows 'scheme1_dil', 'scheme2_dil'; several minutes each on the 21-state plant).
    reading: how Sz and Sw enter (`WEIGHT_READINGS`)."""
    plant = generalized_plant(params, servo, reading=reading)
    rows = {}
    results = {}
    for s in schemes:
        if progress:
            progress(f"solving {s} LMIs ({plant.sys.nstates} plant states)")
        r, relaxed = _solve_relaxing_n1(partial(synthesize, plant, s), s, kw, "scheme2", progress)
        results[s] = r
        rows[s] = _row(r, relaxed, s)
        if progress:
            progress(f"{s}: ||Tqp||_inf {r.Tqp_inf:.4g}, ||Tzw||_2 {r.Tzw_2:.4g}, LMI margin {rows[s]['lmi_margin_min']:.2e}")
    if dilated_eps is not None:
        dkw = {k: v for k, v in kw.items() if k in ("gamma0", "m1", "n1", "a", "b", "rho_u")}
        for s in ("scheme1", "scheme2"):
            if s not in schemes:
                continue
            if progress:
                progress(f"solving {s} by the dilated multi-Lyapunov LMIs (eps {dilated_eps:g}; minutes)")
            r, relaxed = _solve_relaxing_n1(partial(synthesize_dilated, plant, s, eps=dilated_eps), s, dkw,
                                            "scheme2 (dilated)", progress)
            results[s + "_dil"] = r
            rows[s + "_dil"] = _row(r, relaxed, s)
            if progress:
                progress(f"{s} (dilated): ||Tqp||_inf {r.Tqp_inf:.4g}, ||Tzw||_2 {r.Tzw_2:.4g}, "
                         f"bounds {r.bound_hinf:.4g} / {r.bound_h2:.4g}")
    return {"rows": rows, "passive": passive_norms(plant), "plant_order": plant.sys.nstates, "weights": reading,
            "servo": {"f_hz": servo.f_hz, "zeta": servo.zeta, "gain_n_per_a": servo.gain_n_per_a},
            "_results": results, "_plant": plant}
