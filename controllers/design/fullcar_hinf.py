"""Full-car H-infinity output feedback and controller order reduction (section 4.6,
eq. 4.61-4.63, Tables 4.10-4.11, Figures 4.40-4.44).

Plant G0 (eq. 4.61): the 7-DOF car of ``controllers.models.full_car`` (Table 4.12), state
in the chapter's order, w = road displacements x0A..x0D [m], u = actuator forces fA..fD [N],
z = [x2'', phi'', theta'', x2i - x1i (4), fi (4)] (11 outputs), y = [x2'', phi', theta'].

Weighted generalised plant (Figure 4.39): z_bar = Sz Wperf z, w = Sw w_bar with
W1 = (s^2 + 314.2 s + 987)/(s^2 + 43.98 s + 987) on x2'', W2 = (s^2 + 50.27 s + 25.72)/
(s^2 + 7.037 s + 25.72) on phi'' and theta'', Sw = 1e-4 I4 and
Sz = diag(6, 5, 5, 25, 25, 25, 25, 0.022 x 4). The chapter's Sz prints ten entries for eleven
outputs (OCR dropped one 25: all four deflections get 25 here), and its Wperf prints nine.

Choice the chapter leaves open: the standard H-inf problem needs D21 of full row rank, and
y has no direct feedthrough from the road, so white sensor noise n (3 channels, weights
`noise` in m/s^2, rad/s, rad/s per unit w_bar) is added to y. It also makes the design
honest about the sensors. Default NOISE = (0.01 m/s^2, 0.001 rad/s, 0.001 rad/s) per unit
w_bar (one unit of w_bar is 0.1 mm of road). Order: 14 (car) + 6 (three second-order weights) = 20, the chapter's
controller order.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from controllers.design import reduction as red
from controllers.models import full_car
from controllers.params import FullCarParams

__all__ = [
    "CHAPTER_TABLE_4_10",
    "CHAPTER_TABLE_4_11",
    "FullCarHinf",
    "closed_loop",
    "design_fullcar_hinf",
    "generalized_plant",
    "reduction_tables",
]

W1_NUM, W1_DEN = (1.0, 314.2, 987.0), (1.0, 43.98, 987.0)
W2_NUM, W2_DEN = (1.0, 50.27, 25.72), (1.0, 7.037, 25.72)
SZ = (6.0, 5.0, 5.0, 25.0, 25.0, 25.0, 25.0, 0.022, 0.022, 0.022, 0.022)
SW = 1e-4
NOISE = (1e-2, 1e-3, 1e-3)   # sensor noise per unit w_bar: x2'' [m/s^2], phi', theta' [rad/s]
Z_NAMES = ("x2_acc", "phi_acc", "theta_acc", "defl_A", "defl_B", "defl_C", "defl_D",
           "f_A", "f_B", "f_C", "f_D")
Y_NAMES = ("x2_acc", "phi_dot", "theta_dot")

# Table 4.10 (OHNR of the 20th-order controller): order -> (lambda, lambda/||K||_H, beta,
# beta/||K||_inf, gamma_i, (gamma_i - gamma_20)/gamma_20, eta_i, (eta_i - eta_20)/eta_20)
CHAPTER_TABLE_4_10 = {
    10: (360.4, 0.048, 438.1, 0.031, 0.8503, 0.031, 83796, 0.346),
    9: (817.6, 0.108, 1019.9, 0.073, 0.8434, 0.023, 56810, -0.087),
    8: (1267.5, 0.168, 2257.5, 0.161, 0.8629, 0.046, 100640, 0.617),
    7: (1373.6, 0.182, 2454.9, 0.175, 0.8666, 0.051, 118900, 0.910),
    6: (1540.7, 0.204, 2031.1, 0.144, 0.8479, 0.028, 85922, 0.380),
    5: (1700.8, 0.225, 2095.7, 0.149, 0.8470, 0.027, 89639, 0.440),
}
# Table 4.11 (order 8): method -> (||E8||_H, ||E8||_inf, ||T_8 zbar wbar||_inf)
CHAPTER_TABLE_4_11 = {"mt": (7570.7, 14072.0, 0.9677), "bt": (2292.3, 3652.3, 0.8386),
                   "ohnr": (1267.5, 2257.5, 0.8633)}


def _weight(num, den) -> control.StateSpace:
    return control.ss(control.tf(list(num), list(den)))


def open_loop_plant(params: FullCarParams | None = None) -> control.StateSpace:
    """G0 of eq. 4.61: inputs [x0A..x0D, fA..fD], outputs [z (11), y (3)] (unweighted)."""
    car = full_car(params)
    n = car.A.shape[0]
    st = list(car.states)
    acc_C, acc_Du, acc_Dw = car.C[:3], car.D1[:3], car.D2[:3]
    defl_C = car.C[3:7]
    Cz = np.vstack([acc_C, defl_C, np.zeros((4, n))])
    Dzw = np.vstack([acc_Dw, np.zeros((8, 4))])
    Dzu = np.vstack([acc_Du, np.zeros((4, 4)), np.eye(4)])
    rate_rows = np.zeros((2, n))
    rate_rows[0, st.index("phi_dot")] = 1.0
    rate_rows[1, st.index("theta_dot")] = 1.0
    Cy = np.vstack([acc_C[0:1], rate_rows])
    Dyw = np.vstack([acc_Dw[0:1], np.zeros((2, 4))])
    Dyu = np.vstack([acc_Du[0:1], np.zeros((2, 4))])
    return control.ss(car.A, np.hstack([car.E, car.B]), np.vstack([Cz, Cy]),
                      np.block([[Dzw, Dzu], [Dyw, Dyu]]))


def generalized_plant(params: FullCarParams | None = None,
                      noise: tuple[float, float, float] = NOISE) -> control.StateSpace:
    """Weighted plant: inputs [w_bar (4), n (3), u (4)], outputs [z_bar (11), y (3)]."""
    G0 = open_loop_plant(params)
    # input map: [w_bar, n, u] -> [x0, u] ; noise goes straight to y below
    Min = np.zeros((8, 11))
    Min[:4, :4] = SW * np.eye(4)
    Min[4:, 7:] = np.eye(4)
    G = control.series(control.ss(np.zeros((0, 0)), np.zeros((0, 11)), np.zeros((8, 0)), Min), G0)
    Wperf = control.append(_weight(W1_NUM, W1_DEN), _weight(W2_NUM, W2_DEN), _weight(W2_NUM, W2_DEN),
                           *[control.ss([], [], [], [[1.0]]) for _ in range(8)])
    Sz = control.ss([], [], [], np.diag(SZ))
    Wz = control.series(Wperf, Sz)
    Wout = control.append(Wz, control.ss([], [], [], np.eye(3)))
    P = control.series(G, Wout)
    Dn = np.zeros((14, 11))
    Dn[11:, 4:7] = np.diag(noise)
    return control.ss(P.A, P.B, P.C, P.D + Dn)


@dataclass
class FullCarHinf:
    K: control.StateSpace            # controller y -> u (positive feedback convention u = K y)
    gamma: float                     # ||T_zbar wbar||_inf of the full-order loop
    P: control.StateSpace            # generalised plant
    G0: control.StateSpace           # unweighted plant
    rcond: Any = None
    hinfsyn_check: dict[str, Any] | None = None


def _try_gamma(P: control.StateSpace, gamma: float, nmeas: int, ncon: int):
    """Central controller at gamma (SLICOT SB10FD) if it verifiably achieves it, else None."""
    import slycot

    try:
        Ak, Bk, Ck, Dk, rcond = slycot.sb10fd(P.nstates, P.ninputs, P.noutputs, ncon, nmeas, gamma,
                                              P.A, P.B, P.C, P.D)
    except Exception:
        return None
    K = control.ss(Ak, Bk, Ck, Dk)
    CL = closed_loop(P, K, nmeas, ncon)
    if not _stable(CL):
        return None
    norm = red.hinf_norm(CL)
    if not norm <= gamma * (1 + 1e-6):
        return None
    return K, norm, rcond


def hinf_synthesis(P: control.StateSpace, nmeas: int, ncon: int, rtol: float = 2e-3,
                   gamma_max: float = 1e4) -> tuple[control.StateSpace, float, Any]:
    """Gamma bisection over SB10FD with every candidate checked by its closed-loop norm.

    python-control's ``hinfsyn`` (SB10AD) returns gamma = 0.375 on the full-car plant with an
    X-Riccati rcond of 4e-16 and a controller whose closed loop has norm 2.8 (see
    ``FullCarHinf.hinfsyn_check``): its gamma iteration accepts numerically failed Riccati
    solutions. So each gamma here counts as
    achieved only if the loop is stable and ||F_l(P, K)||_inf <= gamma. Returns
    (K, achieved closed-loop norm, SB10FD rcond) at the smallest verified gamma."""
    hi = 1.0
    best = _try_gamma(P, hi, nmeas, ncon)
    while best is None:
        hi *= 4.0
        if hi > gamma_max:
            raise ValueError("no admissible H-inf controller up to gamma_max")
        best = _try_gamma(P, hi, nmeas, ncon)
    hi = min(hi, best[1] * (1 + 1e-6))
    lo = 0.0
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        got = _try_gamma(P, mid, nmeas, ncon)
        if got is None:
            lo = mid
        else:
            best, hi = got, min(mid, got[1] * (1 + 1e-6))
    return best


def design_fullcar_hinf(params: FullCarParams | None = None,
                        noise: tuple[float, float, float] = NOISE) -> FullCarHinf:
    """H-inf output feedback of 4.6.2 (gamma bisection, see `hinf_synthesis`)."""
    P = generalized_plant(params, noise)
    K, gam, rcond = hinf_synthesis(P, 3, 4)
    design = FullCarHinf(K=K, gamma=float(gam), P=P, G0=open_loop_plant(params), rcond=rcond)
    # what python-control's hinfsyn reports on the same plant, and what its controller achieves
    try:
        K2, _, g2, rc2 = control.hinfsyn(P, 3, 4)
        CL2 = closed_loop(P, K2)
        design.hinfsyn_check = {"gamma_reported": float(g2),
                                "closed_loop_norm": red.hinf_norm(CL2) if _stable(CL2) else float("inf"),
                                "x_riccati_rcond": float(rc2[2])}
    except Exception as exc:  # report, never fail the study on the cross-check
        design.hinfsyn_check = {"error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}
    return design


def closed_loop(P: control.StateSpace, K: control.StateSpace, nmeas: int = 3, ncon: int = 4) -> control.StateSpace:
    """Lower LFT F_l(P, K) with u = K y (eq. 4.63); inputs/outputs are P's first blocks."""
    return P.lft(K, nu=ncon, ny=nmeas)


def _stable(sys: control.StateSpace) -> bool:
    return sys.nstates == 0 or bool(np.max(np.linalg.eigvals(sys.A).real) < 0)


def loop_norms(design: FullCarHinf, Ki: control.StateSpace) -> tuple[float, float]:
    """(gamma_i, eta_i): ||T zbar wbar||_inf with the generalised plant (road inputs only),
    ||T zw||_inf with the original plant G0 (eq. 4.63); inf when the loop is unstable."""
    CLg = closed_loop(design.P, Ki)
    CLg = CLg[:, :4]           # road inputs only (the chapter's w_bar), without sensor noise
    CL0 = closed_loop(design.G0, Ki)
    g = red.hinf_norm(CLg) if _stable(CLg) else float("inf")
    e = red.hinf_norm(CL0) if _stable(CL0) else float("inf")
    return g, e


def reduction_tables(design: FullCarHinf, orders=range(10, 4, -1),
                     methods=("ohnr", "bt", "mt"), progress=None) -> dict[str, Any]:
    """Table 4.10 (per order and method) and Table 4.11 (order 8) as dicts."""
    K = design.K
    kh, kinf = red.hankel_norm(K), red.hinf_norm(K)
    g20, e20 = loop_norms(design, K)
    rows: dict[str, dict[int, dict[str, float]]] = {}
    reduced: dict[str, dict[int, control.StateSpace]] = {}
    for m in methods:
        rows[m], reduced[m] = {}, {}
        for k in orders:
            Kk = red.reduce(K, k, m)
            E = K - Kk
            lam, beta = red.hankel_norm(E), red.hinf_norm(E)
            g, e = loop_norms(design, Kk)
            rows[m][k] = {"order": Kk.nstates, "lambda": lam, "lambda_rel": lam / kh, "beta": beta,
                          "beta_rel": beta / kinf, "gamma": g, "gamma_rel": (g - g20) / g20,
                          "eta": e, "eta_rel": (e - e20) / e20}
            reduced[m][k] = Kk
            if progress:
                progress(f"{m} order {k}: ||E||_H {lam:.4g} ||E||_inf {beta:.4g} gamma {g:.4g}")
    hsv = red.hankel_singular_values(red.stable_antistable(K)[0])
    return {"K_order": K.nstates, "K_hankel": kh, "K_hinf": kinf, "gamma_20": g20, "eta_20": e20,
            "gamma_synthesis": design.gamma, "hinfsyn_check": design.hinfsyn_check, "hsv": hsv, "rows": rows, "reduced": reduced,
            "K_stable": _stable(K)}


def frequency_response(design: FullCarHinf, K: control.StateSpace | None, f_hz: np.ndarray,
                       output: int = 0, road_input: int = 0) -> np.ndarray:
    """|z_output / x0_road_input| (j 2 pi f) of the unweighted loop with controller K
    (K None: passive car, u = 0). Output 0 = x2'' [m/s^2 per m]; 3..6 = deflections."""
    sys = design.G0[:11, :4] if K is None else closed_loop(design.G0, K)
    resp = sys[output, road_input](2j * np.pi * np.asarray(f_hz, float))
    return np.abs(np.asarray(resp)).ravel()


def error_sigma_max(K: control.StateSpace, Kk: control.StateSpace, f_hz: np.ndarray) -> np.ndarray:
    """Maximal singular value of E(j 2 pi f) = K - Kk (Figure 4.43)."""
    E = (K - Kk)(2j * np.pi * np.asarray(f_hz, float))
    return np.array([np.linalg.svd(E[:, :, i], compute_uv=False)[0] for i in range(E.shape[2])])
