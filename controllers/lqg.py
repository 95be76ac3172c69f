"""LQG design of section 4.3.5 (eq. 4.22-4.29), with python-control's lqr/lqe.

Plant:   x' = A x + B u + G w,   y = C x + D u + v,
         E[w w^T] = Q0 (process noise intensity), E[v v^T] = R0 (measurement noise).
Cost:    L = E int (x^T Q x + u^T R u + 2 x^T Nc u) dt                       (eq. 4.22-4.23)
Filter:  x^' = A x^ + B u + Ki (y - C x^ - D u),  Ki = P C^T R0^-1          (eq. 4.24-4.25)
         A P + P A^T - P C^T R0^-1 C P + G Q0 G^T = 0                        (eq. 4.26, the
         filter Riccati equation; the chapter prints A^T P + P A, a slip for the filter form)
Control: u = -Kc x^,  Kc = R^-1 (B^T Pc + Nc^T)                              (eq. 4.27-4.28)
         A^T Pc + Pc A - (Pc B + Nc) R^-1 (B^T Pc + Nc^T) + Q = 0           (eq. 4.29)

`design_lqg` is the general function (stable signature, used by the GA+LQG design study).
`quarter_car_lqg_plant` builds the quarter car of eq. 4.34 augmented with the road filter
of eq. 4.17, so that the process noise is white (the road-velocity white noise of 4.3.5):
state z = [x2, x2-x1, x2', x2'-x1', x0], noise w = the white noise of eq. 4.17.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from controllers.models import quarter_car
from controllers.params import QuarterCarParams


@dataclass(frozen=True)
class LQGDesign:
    """Result of design_lqg. Shapes: n states, m inputs, p outputs, q noises.

    Kc (m, n): state-feedback gain, u = -Kc x^ (eq. 4.27-4.28);
    Ki (n, p): Kalman (continuous) filter gain (eq. 4.25);
    Pc (n, n): control Riccati solution (eq. 4.29); P (n, n): filter Riccati solution (eq. 4.26);
    closed_loop_poles: eigenvalues of A - B Kc (state feedback) and of A - Ki C (filter).
    """

    Kc: np.ndarray
    Ki: np.ndarray
    Pc: np.ndarray
    P: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    regulator_poles: np.ndarray
    filter_poles: np.ndarray

    def controller(self) -> control.StateSpace:
        """Observer-based controller y -> u as a continuous StateSpace (eq. 4.24 + 4.27).

        x^' = (A - B Kc - Ki (C - D Kc)) x^ + Ki y,  u = -Kc x^.
        """
        Ac = self.A - self.B @ self.Kc - self.Ki @ (self.C - self.D @ self.Kc)
        return control.ss(Ac, self.Ki, -self.Kc, np.zeros((self.Kc.shape[0], self.Ki.shape[1])))

    def closed_loop(self, E: np.ndarray | None = None) -> control.StateSpace:
        """Plant + observer-based controller, state [x, x^], input the disturbance E (n, k)
        (default: none, B used as a probe), output the plant state x."""
        n = self.A.shape[0]
        E = self.B if E is None else np.atleast_2d(np.asarray(E, dtype=float)).reshape(n, -1)
        top = np.hstack([self.A, -self.B @ self.Kc])
        bottom = np.hstack([self.Ki @ self.C, self.A - self.B @ self.Kc - self.Ki @ self.C])
        Acl = np.vstack([top, bottom])
        Bcl = np.vstack([E, np.zeros_like(E)])
        Ccl = np.hstack([np.eye(n), np.zeros((n, n))])
        return control.ss(Acl, Bcl, Ccl, np.zeros((n, E.shape[1])))


def _mat(value, rows: int | None = None, name: str = "matrix") -> np.ndarray:
    arr = np.atleast_2d(np.asarray(value, dtype=float))
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    if rows is not None and arr.shape[0] != rows:
        if arr.shape[1] == rows and arr.shape[0] == 1:
            arr = arr.T
        else:
            raise ValueError(f"{name} has {arr.shape[0]} rows, expected {rows}")
    return arr


def design_lqg(
    A,
    B,
    C,
    D=None,
    *,
    Q,
    R,
    Nc=None,
    G=None,
    Q0,
    R0,
) -> LQGDesign:
    """LQG design of eq. 4.22-4.29 (continuous time).

    Parameters
    ----------
    A (n, n), B (n, m), C (p, n), D (p, m) or None (zero): plant x' = A x + B u + G w,
        y = C x + D u + v.
    Q (n, n) >= 0, R (m, m) > 0, Nc (n, m) or None: cost weights of eq. 4.22.
    G (n, q) or None (identity): how the process noise enters.
    Q0 (q, q) >= 0: process noise intensity E[w w^T]; R0 (p, p) > 0: measurement noise
        intensity E[v v^T] (eq. 4.24-4.26).

    Returns
    -------
    LQGDesign with Kc (u = -Kc x^) and Ki (Kalman gain).

    Raises ValueError (one line) on bad shapes, non-finite values, or when a Riccati
    equation has no stabilising solution (e.g. (A, B) not stabilisable, R not > 0).

    Example
    -------
    >>> from controllers.lqg import quarter_car_lqg_plant, design_lqg
    >>> plant = quarter_car_lqg_plant()
    >>> d = design_lqg(plant["A"], plant["B"], plant["C"], plant["D"], Q=plant["Q"], R=[[1e-8]],
    ...                G=plant["G"], Q0=[[1.0]], R0=plant["R0"])
    """
    A = _mat(A, name="A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got {A.shape}")
    B = _mat(B, n, "B")
    C = _mat(C, name="C")
    if C.shape[1] != n:
        raise ValueError(f"C has {C.shape[1]} columns, expected {n}")
    m, p = B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else _mat(D, p, "D")
    Q = _mat(Q, n, "Q")
    R = _mat(R, m, "R")
    Nc = np.zeros((n, m)) if Nc is None else _mat(Nc, n, "Nc")
    G = np.eye(n) if G is None else _mat(G, n, "G")
    Q0 = _mat(Q0, G.shape[1], "Q0")
    R0 = _mat(R0, p, "R0")
    if np.any(np.linalg.eigvalsh((R + R.T) / 2) <= 0):
        raise ValueError("R must be positive definite")
    if np.any(np.linalg.eigvalsh((R0 + R0.T) / 2) <= 0):
        raise ValueError("R0 must be positive definite")
    try:
        Kc, Pc, reg_poles = control.lqr(A, B, Q, R, Nc)
        # Filter: the dual problem (eq. 4.25-4.26); python-control lqe(A, G, C, QN, RN).
        Ki, P, filt_poles = control.lqe(A, G, C, Q0, R0)
    except Exception as exc:  # slycot/scipy raise several types; report one line
        raise ValueError(f"LQG Riccati equation has no stabilising solution: {str(exc).splitlines()[0]}") from None
    return LQGDesign(
        Kc=np.asarray(Kc, dtype=float),
        Ki=np.asarray(Ki, dtype=float),
        Pc=np.asarray(Pc, dtype=float),
        P=np.asarray(P, dtype=float),
        A=A,
        B=B,
        C=C,
        D=D,
        regulator_poles=np.asarray(reg_poles),
        filter_poles=np.asarray(filt_poles),
    )


def road_filter(speed_m_s: float, gq_n0: float = 64e-6, n0: float = 0.1, cutoff_hz: float = 0.1) -> tuple[float, float]:
    """Coefficients (a, b) of eq. 4.17, x0' = -a x0 + b w with w unit white noise:
    a = 2 pi f_cutoff [1/s] (= 2 pi n00 u), b = 2 pi n0 sqrt(Gq(n0) u) [m/sqrt(s)]."""
    if not (speed_m_s > 0 and gq_n0 > 0 and n0 > 0 and cutoff_hz > 0):
        raise ValueError("road filter needs speed, Gq(n0), n0 and cut-off > 0")
    return 2.0 * math.pi * cutoff_hz, 2.0 * math.pi * n0 * math.sqrt(gq_n0 * speed_m_s)


def quarter_car_lqg_plant(
    params: QuarterCarParams | None = None,
    cs: float = 400.0,
    speed_m_s: float = 70.0 / 3.6,
    gq_n0: float = 64e-6,
    cutoff_hz: float = 0.1,
    weights: tuple[float, float, float] = (1.0, 1e4, 1e5),
    noise_std: tuple[float, float, float] = (0.05, 1e-4, 1e-4),
) -> dict[str, np.ndarray]:
    """Matrices for design_lqg: quarter car (eq. 4.34, tau = 0) + road filter (eq. 4.17).

    State z = [x2, x2-x1, x2', x2'-x1', x0]; input u [N] (eq. 4.34 convention); noise w unit
    white (eq. 4.17); outputs y = [x2'', x2-x1, x1-x0] (eq. 4.34; D = D1 = -1/m2 on x2'').
    weights = (q_acc, q_def, q_tyre) weigh body acceleration [1/(m/s^2)^2], deflection and
    tyre deflection [1/m^2] in the cost x^T Q x + 2 x^T Nc u + u^T R u derived from the output
    cost q_acc x2''^2 + q_def (x2-x1)^2 + q_tyre (x1-x0)^2 (so Nc and the u^2 part of R come
    from the D1 feedthrough). Returns dict A, B, G, C, D, Q, Nc, R_acc (the D1^2 q_acc part
    of R: add your own control weight to it), R0 (noise_std^2 on the three outputs).
    """
    m = quarter_car(params, cs=cs)
    a, b = road_filter(speed_m_s, gq_n0, cutoff_hz=cutoff_hz)
    A = np.zeros((5, 5))
    A[:4, :4] = m.A
    A[:4, 4:5] = m.E
    A[4, 4] = -a
    B = np.vstack([m.B, [[0.0]]])
    G = np.array([[0.0], [0.0], [0.0], [0.0], [b]])
    C = np.hstack([m.C, np.vstack([[0.0], [0.0], [-1.0]])])
    D = m.D1.copy()
    W = np.diag(weights)
    Q = C.T @ W @ C
    Nc = C.T @ W @ D
    R_acc = D.T @ W @ D
    R0 = np.diag(np.square(noise_std))
    return {"A": A, "B": B, "G": G, "C": C, "D": D, "Q": Q, "Nc": Nc, "R_acc": R_acc, "R0": R0}
