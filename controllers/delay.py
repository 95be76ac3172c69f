"""Delay analysis of x' = A0 x + A1 x(t - tau) for the SMC loops: the exact delay margin
and a delay-dependent LMI criterion (stability test, critical lag, state-feedback design).

(a) Exact margin (``exact_margin``), for a rank-one delayed term A1 = b k (single input,
A1 = B K): det(lambda I - A0 - b k e^{-lambda tau}) = det(lambda I - A0) (1 - T(lambda) e^{-lambda tau})
with T(lambda) = k (lambda I - A0)^-1 b. A root crosses the imaginary axis at j w, w > 0,
exactly when |T(jw)| = 1 and tau = (arg T(jw) mod 2 pi) / w. If A0 + A1 is Hurwitz (stable at
tau = 0), the margin is the smallest such tau over all crossing frequencies (inf when
|T(jw)| = 1 has no solution: stable for every lag); if A0 + A1 is not Hurwitz, it is 0.
Crossing frequencies are found on a dense log grid of w and refined with brentq.

(b) LMI criterion (``lmi_stable`` / ``lmi_margin``): Fridman's descriptor method with the
Jensen inequality (E. Fridman, Introduction to Time-Delay Systems, Birkhauser 2014,
sec. 3.6, the Lyapunov-Krasovskii functional
    V = x'P x + int_{t-h}^t x'S x ds + h int_{-h}^0 int_{t+th}^t x''R x'' ds dth
with the descriptor terms 2 [x'P2' + x''P3'] (A0 x + A1 x(t-h) - x') = 0). Stability for the
constant lag h follows if there are P > 0, S > 0, R > 0 and P2, P3 (any) with

    [ P2'A0 + A0'P2 + S - R    P - P2' + A0'P3      R + P2'A1 ]
    [ *                        -P3 - P3' + h^2 R    P3'A1     ]  < 0.
    [ *                        *                    -(S + R)  ]

(The printed LMI 4.40 is garbled: its (3,3) block is 0, so it can never hold strictly.) It is
only sufficient: its critical lag (bisection on h) is a lower bound of the exact margin.
Solved with cvxpy + Clarabel (SCS's default tolerance reports 'optimal' for violated LMIs);
strictness is >> eps*I with eps above the solver tolerance after a diagonal balancing of
the state; a SolverError counts as infeasible; and every 'feasible' answer is checked by the
eigenvalues of the solved numeric matrices.

(c) Design (``lmi_design``), the chapter's feasp step: with A1 = B K, P3 = eps P2, X = P2^-1,
congruence with diag(X, X, X), Xb = X'PX, Sb = X'SX, Rb = X'RX, Y = K X:

    [ A X + X'A' + Sb - Rb    Xb - X + eps X'A'        Rb + B Y ]
    [ *                       -eps (X + X') + h^2 Rb   eps B Y  ]  < 0,  K = Y X^-1,
    [ *                       *                        -(Sb + Rb) ]

feasible for some scalar eps > 0 (line search). The result is re-checked with (b) and (a).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import brentq

LMI_EPS = 1e-7
"""Strictness margin of the LMIs after normalisation (P <= I); above Clarabel's tolerance."""


# ---------------------------------------------------------------------------------------
# (a) exact margin
# ---------------------------------------------------------------------------------------

def _as_rank_one(A0, b, k):
    A0 = np.asarray(A0, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    k = np.asarray(k, dtype=float).reshape(-1)
    n = A0.shape[0]
    if A0.shape != (n, n) or b.shape != (n,) or k.shape != (n,):
        raise ValueError(f"shapes do not fit: A0 {A0.shape}, b {b.shape}, k {k.shape}")
    if not (np.all(np.isfinite(A0)) and np.all(np.isfinite(b)) and np.all(np.isfinite(k))):
        raise ValueError("A0, b and k must be finite")
    return A0, b, k


def loop_gain(A0, b, k, w: np.ndarray) -> np.ndarray:
    """T(jw) = k (jw I - A0)^-1 b for an array of w [rad/s]."""
    A0, b, k = _as_rank_one(A0, b, k)
    n = A0.shape[0]
    w = np.asarray(w, dtype=float)
    M = 1j * w[:, None, None] * np.eye(n)[None] - A0[None]
    x = np.linalg.solve(M, np.broadcast_to(b.astype(complex), (len(w), n))[..., None])[..., 0]
    return x @ k


@dataclass(frozen=True)
class Margin:
    """Exact delay margin [s] (inf: stable for every lag; 0: unstable without lag), the
    crossing frequency [rad/s] where it happens (nan if none) and all crossings (w, tau)."""

    tau: float
    omega: float
    stable_at_zero: bool
    crossings: tuple[tuple[float, float], ...]


def exact_margin(A0, b, k, w_min: float = 1e-2, w_max: float = 1e5, n_grid: int = 40000) -> Margin:
    """Exact delay margin of x' = A0 x + b k x(t - tau) (module docstring, (a))."""
    A0, b, k = _as_rank_one(A0, b, k)
    stable0 = bool(np.max(np.linalg.eigvals(A0 + np.outer(b, k)).real) < 0)
    w = np.geomspace(w_min, w_max, n_grid)
    mag = np.abs(loop_gain(A0, b, k, w)) - 1.0
    crossings = []
    idx = np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) <= 0)[0]
    f = lambda ww: abs(loop_gain(A0, b, k, np.array([ww]))[0]) - 1.0  # noqa: E731
    for i in idx:
        try:
            wc = brentq(f, w[i], w[i + 1], xtol=1e-12, rtol=1e-12) if mag[i] != mag[i + 1] else w[i]
        except ValueError:
            wc = w[i]
        T = loop_gain(A0, b, k, np.array([wc]))[0]
        tau = (np.angle(T) % (2 * np.pi)) / wc
        crossings.append((float(wc), float(tau)))
    if not stable0:
        return Margin(0.0, math.nan, False, tuple(crossings))
    if not crossings:
        return Margin(math.inf, math.nan, True, ())
    wc, tau = min(crossings, key=lambda c: c[1])
    return Margin(tau, wc, True, tuple(crossings))


def simulate_dde(A0, A1, tau: float, t_end: float, h: float = 1e-4, x_init=None) -> np.ndarray:
    """Norm history of x' = A0 x + A1 x(t - tau) from a constant initial function (RK4 on the
    non-delayed part, the delayed term taken from the stored history, linear interpolation);
    for checking margins. Returns |x(t)| every step."""
    A0 = np.asarray(A0, float)
    A1 = np.asarray(A1, float)
    n = A0.shape[0]
    x = np.ones(n) if x_init is None else np.asarray(x_init, float)
    steps = int(round(t_end / h))
    d = tau / h
    hist = np.zeros((steps + 1, n))
    hist[0] = x
    norms = np.zeros(steps + 1)
    norms[0] = np.linalg.norm(x)

    def delayed(tk: float) -> np.ndarray:
        s = tk / h - d
        if s <= 0:
            return hist[0]
        i = int(s)
        fr = s - i
        return hist[i] if fr == 0 or i + 1 > cur else hist[i] * (1 - fr) + hist[i + 1] * fr

    cur = 0
    for j in range(steps):
        t = j * h
        xd0, xdm, xd1 = delayed(t), delayed(t + h / 2), delayed(t + h)
        k1 = A0 @ x + A1 @ xd0
        k2 = A0 @ (x + h / 2 * k1) + A1 @ xdm
        k3 = A0 @ (x + h / 2 * k2) + A1 @ xdm
        k4 = A0 @ (x + h * k3) + A1 @ xd1
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        cur = j + 1
        hist[cur] = x
        norms[cur] = np.linalg.norm(x)
    return norms


# ---------------------------------------------------------------------------------------
# (b) LMI stability test and critical lag
# ---------------------------------------------------------------------------------------

def _balance(A0: np.ndarray, A1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal similarity T^-1 (.) T that balances |A0| + |A1| (stability is invariant)."""
    _, T = scipy.linalg.matrix_balance(np.abs(A0) + np.abs(A1), permute=False, separate=False)
    Ti = np.diag(1.0 / np.diag(T))
    return Ti @ A0 @ T, Ti @ A1 @ T


def _solve(problem) -> bool:
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem.solve(solver=cp.CLARABEL)
    except (cp.error.SolverError, ArithmeticError, ValueError):
        return False
    return problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


def _neg_def(M: np.ndarray, tol: float) -> bool:
    if not np.allclose(M, M.T, atol=1e-9 * max(1.0, np.abs(M).max())):
        return False
    return bool(np.max(np.linalg.eigvalsh((M + M.T) / 2)) < -tol)


def lmi_stable(A0, A1, K=None, h: float = 0.0) -> bool:
    """True if the LMI of the module docstring (b) certifies x' = A0 x + A1 x(t - h).

    Call as lmi_stable(A, B, K, h) for A1 = B K (B n x 1, K 1 x n), or lmi_stable(A0, A1, None, h).
    """
    import cvxpy as cp

    A0 = np.asarray(A0, float)
    A1 = np.asarray(A1, float)
    if K is not None:
        A1 = A1.reshape(-1, 1) @ np.asarray(K, float).reshape(1, -1)
    if not (math.isfinite(h) and h >= 0):
        raise ValueError(f"lag h must be >= 0 s, got {h!r}")
    A0, A1 = _balance(A0, A1)
    n = A0.shape[0]
    I = np.eye(n)  # noqa: E741  (the identity of the chapter's LMIs)
    P = cp.Variable((n, n), symmetric=True)
    S = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((n, n), symmetric=True)
    P2 = cp.Variable((n, n))
    P3 = cp.Variable((n, n))
    m11 = P2.T @ A0 + A0.T @ P2 + S - R
    m12 = P - P2.T + A0.T @ P3
    m13 = R + P2.T @ A1
    m22 = -P3 - P3.T + (h * h) * R
    m23 = P3.T @ A1
    m33 = -(S + R)
    M = cp.bmat([[m11, m12, m13], [m12.T, m22, m23], [m13.T, m23.T, m33]])
    eps = LMI_EPS
    cons = [
        (M + M.T) / 2 << -eps * np.eye(3 * n),
        P >> eps * I, S >> eps * I, R >> eps * I, P << I,
    ]
    prob = cp.Problem(cp.Minimize(0), cons)
    if not _solve(prob):
        return False
    vals = [v.value for v in (P, S, R, P2, P3)]
    if any(v is None for v in vals):
        return False
    Pv, Sv, Rv, P2v, P3v = (np.asarray(v) for v in vals)
    Mv = np.block([
        [P2v.T @ A0 + A0.T @ P2v + Sv - Rv, Pv - P2v.T + A0.T @ P3v, Rv + P2v.T @ A1],
        [(Pv - P2v.T + A0.T @ P3v).T, -P3v - P3v.T + h * h * Rv, P3v.T @ A1],
        [(Rv + P2v.T @ A1).T, (P3v.T @ A1).T, -(Sv + Rv)],
    ])
    tol = eps * 1e-2
    return (_neg_def(Mv, tol) and _neg_def(-Pv, tol) and _neg_def(-Sv, tol) and _neg_def(-Rv, tol))


def lmi_margin(A0, A1, K=None, h_max: float = 1.0, rel_tol: float = 1e-3) -> float | None:
    """Largest lag [s] the LMI (b) certifies, by bisection on h in [0, h_max]; None when it
    certifies not even h = 0 (or A0 + A1 is unstable); h_max when it certifies h_max."""
    if not lmi_stable(A0, A1, K, 0.0):
        return None
    if lmi_stable(A0, A1, K, h_max):
        return h_max
    lo, hi = 0.0, h_max
    # a first bracket on a log scale keeps the number of SDPs small for small margins
    probe = h_max / 2
    while probe > 1e-6 and not lmi_stable(A0, A1, K, probe):
        hi = probe
        probe /= 4
    lo = probe if probe > 1e-6 else 0.0
    while hi - lo > rel_tol * max(hi, 1e-9):
        mid = 0.5 * (lo + hi)
        if lmi_stable(A0, A1, K, mid):
            lo = mid
        else:
            hi = mid
    return lo


# ---------------------------------------------------------------------------------------
# (c) LMI state-feedback design for a given lag
# ---------------------------------------------------------------------------------------

def lmi_design(A, B, h: float, eps_grid=(0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0)) -> np.ndarray | None:
    """A gain K (1 x n) with u = K x such that the LMI (c) certifies x' = A x + B K x(t - h)
    (the chapter's feasp step), minimising a bound on |Y| for the first eps of eps_grid that
    works; None when no eps works. The result is re-checked with lmi_stable."""
    import cvxpy as cp

    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(-1, 1)
    n = A.shape[0]
    _, T = scipy.linalg.matrix_balance(np.abs(A), permute=False, separate=False)
    t = np.diag(T)
    Ab = A * (1.0 / t)[:, None] * t[None, :]
    Bb = B / t[:, None]
    I = np.eye(n)  # noqa: E741  (the identity of the chapter's LMIs)
    for e in eps_grid:
        Xb = cp.Variable((n, n), symmetric=True)
        Sb = cp.Variable((n, n), symmetric=True)
        Rb = cp.Variable((n, n), symmetric=True)
        X = cp.Variable((n, n))
        Y = cp.Variable((1, n))
        kap = cp.Variable()
        m11 = Ab @ X + X.T @ Ab.T + Sb - Rb
        m12 = Xb - X + e * X.T @ Ab.T
        m13 = Rb + Bb @ Y
        m22 = -e * (X + X.T) + (h * h) * Rb
        m23 = e * Bb @ Y
        m33 = -(Sb + Rb)
        M = cp.bmat([[m11, m12, m13], [m12.T, m22, m23], [m13.T, m23.T, m33]])
        cons = [
            (M + M.T) / 2 << -LMI_EPS * np.eye(3 * n),
            Xb >> I, Sb >> LMI_EPS * I, Rb >> LMI_EPS * I,
            cp.bmat([[kap * np.eye(1), Y], [Y.T, np.eye(n)]]) >> 0,
        ]
        prob = cp.Problem(cp.Minimize(kap), cons)
        if not _solve(prob) or X.value is None:
            continue
        try:
            Kb = Y.value @ np.linalg.inv(X.value)
        except np.linalg.LinAlgError:
            continue
        K = (Kb / t[None, :])[0]  # back to the original coordinates: u = Kb z, z = x / t
        if lmi_stable(A, B, K, h):
            return K
    return None


# ---------------------------------------------------------------------------------------
# The SMC loops, linearised in the boundary layer
# ---------------------------------------------------------------------------------------

def _smc_terms(gains, params, cs: float):
    """A, B (vector), G, K, GB and beta_eff = beta + alpha/phi of the SMC on eq. 4.34."""
    from controllers.models import quarter_car

    m = quarter_car(params, cs=cs)
    A, B = m.A, m.B[:, 0]
    G = np.asarray(gains.G, float)
    K = np.asarray(gains.K, float)
    return A, B, G, K, float(G @ B), gains.beta + gains.alpha / gains.phi


def smc_loop(gains, params=None, cs: float = 400.0, controller: str = "I", predictor: str = "exact"):
    """(A0, b, k) of the linearised closed loop that the SMC law of eq. 4.35-4.38 makes with
    the plant x' = A x + B u(t - tau), as a function of the plant lag tau.

    Linearisation: sat(s/phi) = s/phi inside the boundary layer, so the reaching law is
    s' = -beta_eff s with beta_eff = beta + alpha/phi; ideal actuator (no semi-active clip,
    no Bingham saturation); road input w = 0 (it does not affect stability).
    - controller 'I' (ring-buffer window = the plant lag): the characteristic function
      factors as (lambda + beta_eff)/lambda * (1 - K (lambda I - A)^-1 B e^{-lambda tau})
      (controllers.smc_design docstring), so the reaching mode -beta_eff is decoupled and the
      loop is x' = A x + B K x(t - tau): returns (A, B, K).
      That is the ``predictor='integral'`` law (eq. 4.35 as printed).
    - controller 'I' with ``predictor='exact'`` (the default law, controllers.laws.smc): the
      law acts on z = x^(t + tau), predicted over the ring buffer, and with the window at
      the plant lag z(t) = x(t + tau) on the linear model, so u(t - tau) = K x(t) - ... and
      the loop is delay-free, x' = (A + B K) x, with the reaching mode decoupled: returns
      (A + B K, B, 0), whose exact margin is infinite when A + B K is Hurwitz.
    - controller 'II' (no ring buffer): state [x, s], s' = GB u(t - tau) - GB K x,
      u = K x - beta_eff/GB s: returns A0 = [[A, 0], [-GB K, 0]], b = [B; GB],
      k = [K, -beta_eff/GB].
    """
    A, B, _, K, gb, beta_eff = _smc_terms(gains, params, cs)
    if predictor not in ("exact", "integral"):
        raise ValueError(f"predictor must be 'exact' or 'integral', got {predictor!r}")
    if controller == "I" and predictor == "exact":
        return A + np.outer(B, K), B.copy(), np.zeros_like(K)
    if controller == "I":
        return A.copy(), B.copy(), K.copy()
    if controller == "II":
        n = A.shape[0]
        A0 = np.zeros((n + 1, n + 1))
        A0[:n, :n] = A
        A0[n, :n] = -gb * K
        b = np.concatenate([B, [gb]])
        k = np.concatenate([K, [-beta_eff / gb]])
        return A0, b, k
    raise ValueError(f"controller must be 'I' or 'II', got {controller!r}")


# ---------------------------------------------------------------------------------------
# (d) controller I with the exact predictor, window fixed, plant lag different
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MismatchMargin:
    """Plant lags [s] between which the predictor SMC, window fixed at tau_design, is stable
    (lower may be 0); the crossing frequencies [rad/s] that bound them."""

    tau_design: float
    lower: float
    upper: float
    omega_lower: float
    omega_upper: float


def predictor_loop_terms(gains, tau_design: float, w: np.ndarray, params=None, cs: float = 400.0):
    """a(jw), b(jw) of the characteristic function a(l) - b(l) e^{-l tau_p} of the
    predictor SMC (controllers.laws.smc, predictor 'exact') with window tau_design on the
    plant x' = A x + B u(t - tau_p), linearised as in smc_loop (boundary layer, ideal
    actuator, w = 0):

        z = e^{A tau_d} x + P(l) u,  P(l) = (l I - A)^-1 (I - e^{-(l I - A) tau_d}) B,
        u = H(l) z,  H(l) = K - beta_eff/GB (G - G (A + B K) / l),
        a = 1 - H P,  b = H e^{A tau_d} (l I - A)^-1 B.

    At tau_p = tau_d, a - b e^{-l tau_d} = 1 - H (l I - A)^-1 B: the delay-free loop.
    """
    return _predictor_evaluator(gains, tau_design, params, cs)(w)


def _predictor_evaluator(gains, tau_design: float, params, cs: float):
    """w [rad/s] -> (a(jw), b(jw)) of predictor_loop_terms, with the model built once."""
    A, B, G, K, gb, beta_eff = _smc_terms(gains, params, cs)
    phi = scipy.linalg.expm(A * tau_design)
    h_const = K - beta_eff / gb * G
    h_int = beta_eff / gb * (G @ (A + np.outer(B, K)))
    eye = np.eye(A.shape[0])

    def terms(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.empty(w.size, complex)
        b = np.empty(w.size, complex)
        for i, ww in enumerate(w):
            lam = 1j * ww
            H = h_const + h_int / lam
            res = np.linalg.solve(lam * eye - A, eye)
            P = res @ (eye - np.exp(-lam * tau_design) * phi) @ B
            a[i] = 1.0 - H @ P
            b[i] = H @ phi @ res @ B
        return a, b

    return terms


def predictor_mismatch_margin(gains, tau_design: float, params=None, cs: float = 400.0,
                              tau_max: float = 1.0, w_min: float = 0.05, w_max: float = 3000.0,
                              n_grid: int = 6000) -> MismatchMargin:
    """Stable interval of plant lags around tau_design for the predictor SMC (window fixed).

    A root of a - b e^{-l tau_p} crosses the imaginary axis at j w exactly when
    |a(jw)| = |b(jw)| and tau_p = (arg(b/a) + 2 pi m) / w. The loop is stable at
    tau_p = tau_design when A + B K is Hurwitz (delay-free there); the nearest crossing lags
    below and above bound the interval. upper = inf when none up to tau_max [s].
    """
    terms = _predictor_evaluator(gains, tau_design, params, cs)
    w = np.geomspace(w_min, w_max, n_grid)
    a, b = terms(w)
    f = np.abs(a) - np.abs(b)

    def diff(ww: float) -> float:
        aa, bb = terms(np.array([ww]))
        return float(abs(aa[0]) - abs(bb[0]))

    lower, upper = 0.0, math.inf
    w_lo = w_up = math.nan
    for i in np.nonzero(np.sign(f[:-1]) * np.sign(f[1:]) <= 0)[0]:
        try:
            wc = brentq(diff, w[i], w[i + 1], xtol=1e-10) if f[i] != f[i + 1] else w[i]
        except ValueError:
            wc = w[i]
        aa, bb = terms(np.array([wc]))
        base = (np.angle(bb[0] / aa[0]) % (2 * np.pi)) / wc
        step = 2 * np.pi / wc
        m = 0
        while base + m * step <= tau_max:
            tau_p = base + m * step
            if tau_p > tau_design + 1e-9 and tau_p < upper:
                upper, w_up = tau_p, wc
            elif tau_p < tau_design - 1e-9 and tau_p > lower:
                lower, w_lo = tau_p, wc
            m += 1
    return MismatchMargin(tau_design, float(lower), float(upper), float(w_lo), float(w_up))
