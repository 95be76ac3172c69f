"""State-space models built from parameters (python-control StateSpace objects).

Quarter car with MR lag, eq. 4.34. Half car (eq. 4.1-4.3) and full car (eq. 4.54-4.61)
are added beside it.
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from controllers.params import FullCarParams, HalfCarParams, QuarterCarParams


@dataclass(frozen=True)
class _LinearModel:
    """x' = A x + B f + E w,  y = C x + D1 f + D2 w: the matrices every model here carries."""

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    D1: np.ndarray
    D2: np.ndarray

    def _statespace(self, inputs, outputs, states) -> control.StateSpace:
        """x' = A x + [B E] [f; w], y = C x + [D1 D2] [f; w] with named signals."""
        return control.ss(self.A, np.hstack([self.B, self.E]), self.C, np.hstack([self.D1, self.D2]),
                          inputs=list(inputs), outputs=list(outputs), states=list(states))


QUARTER_STATES = ("body_disp", "deflection", "body_vel", "deflection_rate")
QUARTER_OUTPUTS = ("body_accel", "deflection", "tyre_deflection")


@dataclass(frozen=True)
class QuarterCarModel(_LinearModel):
    """Quarter car of eq. 4.34: x' = A x + B u(t - tau) + E w,  y = C x + D1 u + D2 w.

    State x = [x2, x2-x1, x2', x2'-x1'] (m, m, m/s, m/s); u = F_MR sgn(v) [N], the damper's
    controllable force acting to extend (positive u pushes body down, wheel up);
    w = x0, the post/road displacement [m]; y = [x2'', x2-x1, x1-x0] (m/s^2, m, m).
    D1 is -1/m2 (the chapter prints +1/m2, a slip: it must agree with B).
    cs is the damper's viscous coefficient [N s/m], part of A.
    """

    params: QuarterCarParams
    cs: float

    def statespace(self) -> control.StateSpace:
        """Continuous StateSpace with inputs [u, w] and outputs y."""
        return self._statespace(["u", "w"], QUARTER_OUTPUTS, QUARTER_STATES)


def quarter_car(params: QuarterCarParams | None = None, cs: float = 1317.0) -> QuarterCarModel:
    """Build eq. 4.34 for the given parameters; cs [N s/m] is the damper's viscous term."""
    p = params or QuarterCarParams()
    ks, kt, m2, m1 = p.ks, p.kt, p.m2, p.m1
    A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, -ks / m2, 0.0, -cs / m2],
            [kt / m1, -ks / m1 - kt / m1 - ks / m2, 0.0, -cs / m1 - cs / m2],
        ]
    )
    B = np.array([[0.0], [0.0], [-1.0 / m2], [-1.0 / m2 - 1.0 / m1]])
    E = np.array([[0.0], [0.0], [0.0], [-kt / m1]])
    C = np.array(
        [
            [0.0, -ks / m2, 0.0, -cs / m2],
            [0.0, 1.0, 0.0, 0.0],
            [1.0, -1.0, 0.0, 0.0],
        ]
    )
    D1 = np.array([[-1.0 / m2], [0.0], [0.0]])
    D2 = np.array([[0.0], [0.0], [-1.0]])
    return QuarterCarModel(A=A, B=B, E=E, C=C, D1=D1, D2=D2, params=p, cs=cs)


# ---------------------------------------------------------------------------------------------
# Half car (eq. 4.1-4.3) and full car (eq. 4.54-4.61), assembled from M, C, K.
#
# Both are "body + wheels" systems: generalised coordinates q = [body coordinates, wheel
# displacements x1i]. The body point above corner i moves x2i = T[i] . body (small angles:
# x2f = x2 - a theta, x2r = x2 + b theta, eq. 4.3; x2A = x2 - a theta + t phi, ...). With the
# relative displacement s_i = x1i - x2i = S q, S = [-T, I]:
#   suspension force on the body at i   F_i = ks_i s_i + cs_i s_i' + f_i       (eq. 4.54-4.56)
#   wheel i                             m1i x1i'' = kt_i (x0i - x1i) - F_i     (eq. 4.57-4.60)
# so  M q'' + S' Cs S q' + (S' Ks S + Kt) q = Kt_road x0 - S' f   (eq. 4.3's matrix form; the
# chapter writes [K] X0 on the right, a slip for the tyre matrix [Kt] X0).
# f_i is the chapter's actuator force: it pushes the body up and the wheel down, so for an MR
# damper f_i = -u_i in eq. 4.34's convention (u = F_MR sgn(x2i' - x1i')).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleModel(_LinearModel):
    """x' = A x + B f + E x0,  y = C x + D1 f + D2 x0 (half or full car).

    State, input and output names are in `states`, `force_inputs`, `road_inputs`, `outputs`
    (SI: m, rad, m/s, rad/s; N; m; m/s^2, rad/s^2, m). M, Cd, K are the second-order matrices
    in the generalised coordinates `coordinates`.
    """

    M: np.ndarray
    Cd: np.ndarray
    K: np.ndarray
    coordinates: tuple[str, ...]
    states: tuple[str, ...]
    force_inputs: tuple[str, ...]
    road_inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    params: object

    def statespace(self) -> control.StateSpace:
        """Continuous StateSpace with inputs [f..., x0...] and named states/outputs."""
        return self._statespace(self.force_inputs + self.road_inputs, self.outputs, self.states)

    def natural_frequencies(self) -> np.ndarray:
        """Undamped natural frequencies [Hz], ascending: sqrt(eig(M^-1 K)) / 2 pi."""
        w2 = np.linalg.eigvals(np.linalg.solve(self.M, self.K)).real
        return np.sort(np.sqrt(w2)) / (2.0 * np.pi)


def _body_wheel_model(
    body_masses: list[float],
    geometry: np.ndarray,
    m1: list[float],
    ks: list[float],
    cs: list[float],
    kt: list[float],
    body_names: list[str],
    corners: list[str],
    state_order: list[str],
    body_accel_names: list[str],
    params: object,
) -> VehicleModel:
    """Assemble M, C, K for a rigid body on corners and build the first-order model."""
    nb, nw = len(body_masses), len(m1)
    T = np.asarray(geometry, dtype=float)  # (nw, nb)
    S = np.hstack([-T, np.eye(nw)])  # s = x1 - x2_corner
    M = np.diag(np.array(list(body_masses) + list(m1), dtype=float))
    Cd = S.T @ np.diag(cs) @ S
    K = S.T @ np.diag(ks) @ S
    K[nb:, nb:] += np.diag(kt)
    Bq = -S.T  # generalised force of f
    Eq = np.vstack([np.zeros((nb, nw)), np.diag(kt)])
    n = nb + nw
    Minv = np.linalg.inv(M)
    coords = [*body_names, *(f"x1_{c}" for c in corners)]
    rates = [f"{q}_dot" for q in coords]
    natural = coords + rates  # [q, q']
    A_nat = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ Cd]])
    B_nat = np.vstack([np.zeros((n, nw)), Minv @ Bq])
    E_nat = np.vstack([np.zeros((n, nw)), Minv @ Eq])
    perm = [natural.index(name) for name in state_order]
    P = np.eye(2 * n)[perm]  # x = P x_nat
    A = P @ A_nat @ P.T
    B = P @ B_nat
    E = P @ E_nat
    # outputs: body accelerations, suspension deflections x2i - x1i, tyre deflections x1i - x0i
    acc_rows = (A_nat[n : n + nb], B_nat[n : n + nb], E_nat[n : n + nb])
    defl = np.hstack([-S, np.zeros((nw, n))])  # x2i - x1i = -s
    tyre = np.hstack([np.zeros((nw, nb)), np.eye(nw), np.zeros((nw, n))])
    C_nat = np.vstack([acc_rows[0], defl, tyre])
    C = C_nat @ P.T
    D1 = np.vstack([acc_rows[1], np.zeros((2 * nw, nw))])
    D2 = np.vstack([acc_rows[2], np.zeros((nw, nw)), -np.eye(nw)])
    outputs = (
        *body_accel_names,
        *(f"deflection_{c}" for c in corners),
        *(f"tyre_deflection_{c}" for c in corners),
    )
    return VehicleModel(
        A=A, B=B, E=E, C=C, D1=D1, D2=D2, M=M, Cd=Cd, K=K,
        coordinates=tuple(coords), states=tuple(state_order),
        force_inputs=tuple(f"f_{c}" for c in corners), road_inputs=tuple(f"x0_{c}" for c in corners),
        outputs=outputs, params=params,
    )


HALF_CAR_CORNERS = ("F", "R")
HALF_CAR_STATES = ("x2", "theta", "x1_F", "x1_R", "x2_dot", "theta_dot", "x1_F_dot", "x1_R_dot")


def half_car(params: HalfCarParams | None = None) -> VehicleModel:
    """4-DOF half car, eq. 4.1-4.3 (pitch plane; body x2, pitch theta, wheels x1f, x1r).

    x2f = x2 - a theta, x2r = x2 + b theta (theta > 0: nose down). State
    [x2, theta, x1f, x1r, x2', theta', x1f', x1r']; inputs f_F, f_R (actuator forces up on the
    body, N) and x0_F, x0_R (road, m); outputs x2'', theta'', deflections x2f-x1f, x2r-x1r and
    tyre deflections x1f-x0f, x1r-x0r.
    """
    p = params or HalfCarParams()
    geometry = np.array([[1.0, -p.a], [1.0, p.b]])
    return _body_wheel_model(
        [p.m2, p.i_pitch], geometry, [p.m1f, p.m1r], [p.ksf, p.ksr], [p.csf, p.csr], [p.ktf, p.ktr],
        ["x2", "theta"], list(HALF_CAR_CORNERS), list(HALF_CAR_STATES),
        ["body_accel", "pitch_accel"], p,
    )


FULL_CAR_CORNERS = ("A", "B", "C", "D")
"""The chapter's corner names; A, B, C, D = FL, FR, RL, RR."""
FULL_CAR_STATES = (
    "x2", "x2_dot", "phi", "phi_dot", "theta", "theta_dot",
    "x1_A_dot", "x1_B_dot", "x1_C_dot", "x1_D_dot", "x1_A", "x1_B", "x1_C", "x1_D",
)
"""The chapter's state order for eq. 4.61."""


def full_car(params: FullCarParams | None = None) -> VehicleModel:
    """7-DOF full car, eq. 4.54-4.61, Table 4.12 (bounce x2, roll phi, pitch theta, 4 wheels).

    Corner body points: x2A = x2 - a theta + t phi, x2B = x2 - a theta - t phi,
    x2C = x2 + b theta + t phi, x2D = x2 + b theta - t phi (phi > 0: left side, A and C, up;
    theta > 0: nose down), as eq. 4.55-4.56 imply. The printed 4.54 has OCR slips (k_sC on a
    velocity, a k_sD twice); this is the consistent form. State in the chapter's order
    (FULL_CAR_STATES); inputs f_A..f_D (up on the body, N) and x0_A..x0_D (m); outputs
    x2'', phi'', theta'' (the chapter's z without the f echo), deflections x2i - x1i and tyre
    deflections x1i - x0i.
    """
    p = params or FullCarParams()
    # body coordinates in the order [x2, phi, theta]
    geometry = np.array(
        [
            [1.0, p.t, -p.a],
            [1.0, -p.t, -p.a],
            [1.0, p.t, p.b],
            [1.0, -p.t, p.b],
        ]
    )
    ks = [p.ks_front, p.ks_front, p.ks_rear, p.ks_rear]
    cs = [p.cs_front, p.cs_front, p.cs_rear, p.cs_rear]
    return _body_wheel_model(
        [p.m2, p.i_roll, p.i_pitch], geometry, [p.m1] * 4, ks, cs, [p.kt] * 4,
        ["x2", "phi", "theta"], list(FULL_CAR_CORNERS), list(FULL_CAR_STATES),
        ["body_accel", "roll_accel", "pitch_accel"], p,
    )
