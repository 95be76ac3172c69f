"""Full-car (7-DOF) estimator and delay predictor for controllers I and II on the 4-post rig.

On the full plant the four corners are not four quarter cars: heave, pitch and roll couple
them, and a corner's body point moves with what the other three dampers do. So here:

- ``FullCarEstimator``: one steady-state Kalman filter on the 7-DOF car of eq. 4.54-4.61
  (Table 4.12, with the MR damper's viscous cs at every corner), state [x2, x2', phi, phi',
  theta, theta', x1A'..x1D', x1A..x1D] plus one damper-force error state per corner (as in
  controllers.estimator, first-order Markov), from the 12 DAQ channels of one sample (body
  acceleration at each corner, four deflections, four tyre loads) with the four post
  displacements and the loop's four believed damper forces as known inputs (FOH over the
  sample). Each corner's estimate is the quarter-car-like state the laws use,
  [x2i, x2i - x1i, x2i', x2i' - x1i'], of the corner's body point x2i = x2 + t_i phi + l_i theta.
- ``FullCarPredictor``: the state at t + tau from the coupled model,
      x(t_k + tau) = Phi^n x_k + sum_j Phi^(n-1-j) Gu u_(k-n+j) + (road held + ramp terms),
  with the last n = tau/dt commanded forces of ALL FOUR dampers (a ring of n x 4), the posts
  taken as ramps over the horizon (post velocity from successive post displacements through a
  first-order filter, as the quarter-car SMC does), projected on the four corner states.
- ``FullCarControl``: estimator + predictor + one SMC law per corner (controllers.laws.smc,
  ``predictor='external'``: the law acts on the predicted corner state it is given) + Bingham
  inverse, and the loop's belief of the coil currents (controllers.lag.LagLine). Controller
  II is the same with tau = 0 (no prediction: the laws see x[k|k]).

Conventions: u_i is eq. 4.34's controllable force (u = F_MR sgn(x2i' - x1i'), pushes the
body down and the wheel up), i.e. f_i = -u_i in controllers.models.full_car.
Pure math (numpy/scipy), deterministic, no I/O.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from controllers import discrete
from controllers.estimator import EstimatorNoise
from controllers.models import full_car
from controllers.params import FullCarParams

N_CORNERS = 4


def corner_geometry(p: FullCarParams) -> np.ndarray:
    """(4, 3) body-point heave of corners A..D (FL FR RL RR) from [x2, phi, theta]."""
    return np.array([[1.0, p.t, -p.a], [1.0, -p.t, -p.a], [1.0, p.t, p.b], [1.0, -p.t, p.b]])


@dataclass(frozen=True)
class FullCarMatrices:
    """Continuous 7-DOF model in the u convention, and the corner projections.

    A (14, 14), Bu (14, 4) on u, Ew (14, 4) on x0; Z (16, 14): rows 4i..4i+3 give corner i's
    [x2i, x2i - x1i, x2i', x2i' - x1i']; Hacc (4, 14), Dacc (4, 4): body acceleration at the
    corners; Hdef (4, 14); Htyre (4, 14) with tyre load kt (x0 - x1) = Htyre x + kt x0."""

    A: np.ndarray
    Bu: np.ndarray
    Ew: np.ndarray
    Z: np.ndarray
    Hacc: np.ndarray
    Dacc: np.ndarray
    Hdef: np.ndarray
    Htyre: np.ndarray
    kt: float


def full_car_matrices(params: FullCarParams | None = None, cs: float = 1000.0) -> FullCarMatrices:
    """The 7-DOF car with damper viscous coefficient cs [N s/m] at all four corners."""
    p = params or FullCarParams()
    p = FullCarParams(**{**p.__dict__, "cs_front": cs, "cs_rear": cs})
    m = full_car(p)
    states = list(m.states)
    ix = {s: states.index(s) for s in states}
    Bu = -m.B  # u = -f
    n = len(states)
    geo = corner_geometry(p)
    body_pos = [ix["x2"], ix["phi"], ix["theta"]]
    body_vel = [ix["x2_dot"], ix["phi_dot"], ix["theta_dot"]]
    corners = ("A", "B", "C", "D")
    Z = np.zeros((4 * N_CORNERS, n))
    Hacc = np.zeros((N_CORNERS, n))
    Dacc = np.zeros((N_CORNERS, N_CORNERS))
    Hdef = np.zeros((N_CORNERS, n))
    Htyre = np.zeros((N_CORNERS, n))
    for i, c in enumerate(corners):
        w_pos, w_vel = ix[f"x1_{c}"], ix[f"x1_{c}_dot"]
        pos = np.zeros(n)
        vel = np.zeros(n)
        pos[body_pos] = geo[i]
        vel[body_vel] = geo[i]
        wheel_p = np.zeros(n)
        wheel_p[w_pos] = 1.0
        wheel_v = np.zeros(n)
        wheel_v[w_vel] = 1.0
        Z[4 * i] = pos
        Z[4 * i + 1] = pos - wheel_p
        Z[4 * i + 2] = vel
        Z[4 * i + 3] = vel - wheel_v
        Hacc[i] = vel @ m.A
        Dacc[i] = vel @ Bu
        Hdef[i] = pos - wheel_p
        Htyre[i] = -p.kt * wheel_p
    return FullCarMatrices(A=m.A, Bu=Bu, Ew=m.E, Z=Z, Hacc=Hacc, Dacc=Dacc, Hdef=Hdef, Htyre=Htyre, kt=p.kt)


def _discretise(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, G0, G1) of controllers.discrete.foh: x[k+1] = Phi x[k] + G0 v[k] + G1 (v[k+1] - v[k])."""
    return discrete.foh(A, B, dt)


class FullCarEstimator:
    """Steady-state Kalman filter of the full car (module doc). ``step(meas, u)`` with meas a
    sequence of 4 (body_accel, deflection, tyre_load, post_disp) tuples [SI] and u the four
    believed forces [N]; returns the 4 corner states. ``K`` is the update gain (18 x 12)."""

    def __init__(self, params: FullCarParams | None = None, cs: float = 1000.0, dt: float = 0.002,
                 noise: EstimatorNoise | None = None) -> None:
        noise = noise or EstimatorNoise()
        self.mats = mats = full_car_matrices(params, cs)
        self.dt = dt
        n = mats.A.shape[0]
        self.n = n
        B = np.hstack([mats.Bu, mats.Ew])  # inputs v = [u (4), w (4)]
        Phi, G0, G1 = _discretise(mats.A, B, dt)
        na = n + N_CORNERS
        rho = math.exp(-dt / noise.force_error_time)
        F = np.zeros((na, na))
        F[:n, :n] = Phi
        F[:n, n:] = G0[:, :N_CORNERS]  # force errors act like u, held over the sample
        F[n:, n:] = rho * np.eye(N_CORNERS)
        Gp = np.vstack([G0 - G1, np.zeros((N_CORNERS, 8))])  # on v[k-1]
        Gk = np.vstack([G1, np.zeros((N_CORNERS, 8))])        # on v[k]
        # measurements z = [acc (4), defl (4), tyre (4)] = H xa + J v
        H = np.zeros((12, na))
        H[0:4, :n] = mats.Hacc
        H[0:4, n:] = mats.Dacc
        H[4:8, :n] = mats.Hdef
        H[8:12, :n] = mats.Htyre
        J = np.zeros((12, 8))
        J[0:4, 0:4] = mats.Dacc
        J[8:12, 4:8] = mats.kt * np.eye(N_CORNERS)
        g_force = np.vstack([G0[:, :N_CORNERS], np.zeros((N_CORNERS, N_CORNERS))])
        g_tyre = np.vstack([G0[:, N_CORNERS:] / mats.kt, np.zeros((N_CORNERS, N_CORNERS))])
        Q = noise.force ** 2 * g_force @ g_force.T + noise.tyre_force ** 2 * g_tyre @ g_tyre.T
        Q[n:, n:] += noise.force_error ** 2 * np.eye(N_CORNERS)
        Q = 0.5 * (Q + Q.T) + 1e-18 * np.eye(na)
        R = np.diag([noise.accel ** 2] * 4 + [noise.deflection ** 2] * 4 + [noise.tyre_load ** 2] * 4)
        P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S.T, (P @ H.T).T).T
        self.K, self.P = K, P
        ikh = np.eye(na) - K @ H
        # xa[k|k] = M xa + Np v[k-1] + Nk v[k] + K z[k]
        self._MN = np.hstack([ikh @ F, ikh @ Gp, ikh @ Gk - K @ J, K])
        self._PF = np.hstack([F, Gp, Gk])
        self.Z = mats.Z
        self.F, self.H = F, H
        self.reset()

    def reset(self) -> None:
        self.xa = np.zeros(self.n + N_CORNERS)
        self._v_prev: np.ndarray | None = None
        self._buf = np.zeros(self._MN.shape[1])
        self.corner_states = np.zeros(4 * N_CORNERS)

    @property
    def x(self) -> np.ndarray:
        """The 14 car states of the last estimate."""
        return self.xa[:self.n]

    def step(self, z: np.ndarray, w: np.ndarray, u: np.ndarray) -> np.ndarray:
        """z: the 12 measurements [acc (4), defl (4), tyre load (4)]; w: the 4 post
        displacements [m]; u: the 4 believed forces [N]. Returns the 16 corner states."""
        na = self.xa.size
        buf = self._buf
        buf[:na] = self.xa
        v = np.concatenate([u, w])
        buf[na:na + 8] = v if self._v_prev is None else self._v_prev
        buf[na + 8:na + 16] = v
        buf[na + 16:] = z
        xa = self._MN @ buf
        if not np.all(np.isfinite(xa)):
            raise ValueError("full-car estimator input is NaN or infinite")
        self.xa = xa
        self._v_prev = v
        self.corner_states = self.Z @ xa[:self.n]
        return self.corner_states

    def predict_only(self, w: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        """A missing sample: predict to it (posts held when w is None)."""
        prev = self._v_prev
        if w is None:
            w = prev[4:] if prev is not None else np.zeros(N_CORNERS)
        v = np.concatenate([u, w])
        vp = v if prev is None else prev
        self.xa = self._PF @ np.concatenate([self.xa, vp, v])
        self._v_prev = v
        self.corner_states = self.Z @ self.xa[:self.n]
        return self.corner_states


class FullCarPredictor:
    """x(t + tau) of the full car, projected on the 16 corner states (module doc), from the
    estimate x_k, the ring of the last n commanded forces of all four dampers (oldest first)
    and the posts as ramps (w + w' s). n = 0: no prediction (the corner states of x_k)."""

    def __init__(self, mats: FullCarMatrices, dt: float, n: int, wdot_filter_s: float = 0.01) -> None:
        self.n = int(n)
        self.dt = dt
        nx = mats.A.shape[0]
        Phi, Gu, _ = _discretise(mats.A, mats.Bu, dt)
        _, Gw, _ = _discretise(mats.A, mats.Ew, dt)
        powers = [np.eye(nx)]
        for _ in range(self.n):
            powers.append(Phi @ powers[-1])
        Z = mats.Z
        wx = Z @ powers[self.n]
        wu = [Z @ powers[self.n - 1 - j] @ Gu for j in range(self.n)]  # each (16, 4), oldest first
        ww = Z @ sum((powers[j] @ Gw for j in range(self.n)), np.zeros_like(Gw))
        wwd = Z @ sum((powers[self.n - 1 - j] @ Gw * (j + 0.5) * dt for j in range(self.n)), np.zeros_like(Gw))
        # one matrix on [x (14), ring (n*4, oldest first, corner-major per slot), w (4), wdot (4)]
        self.W = np.hstack([wx, *wu, ww, wwd]) if self.n else np.zeros((4 * N_CORNERS, 0))
        self.Z = Z
        self._nx = nx
        self._wdot_gain = dt / (dt + wdot_filter_s)
        self.reset()

    def reset(self) -> None:
        n = max(self.n, 1)
        self._ring = np.zeros((2 * n, N_CORNERS))  # doubled: ring[pos : pos + n] is oldest..newest
        self._pos = 0
        self._w_prev: np.ndarray | None = None
        self._wdot = np.zeros(N_CORNERS)
        self._buf = np.zeros(self._nx + self.n * N_CORNERS + 2 * N_CORNERS)

    def observe_posts(self, w: np.ndarray) -> None:
        """Update the filtered post velocity with this sample's post displacements."""
        if self._w_prev is not None:
            self._wdot += self._wdot_gain * ((w - self._w_prev) / self.dt - self._wdot)
        self._w_prev = np.array(w, dtype=float)

    def predict(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The 16 predicted corner states at t + tau."""
        if not self.n:
            return self.Z @ x
        buf = self._buf
        nx, k = self._nx, self.n * N_CORNERS
        buf[:nx] = x
        buf[nx:nx + k] = self._ring[self._pos:self._pos + self.n].ravel()
        buf[nx + k:nx + k + N_CORNERS] = w
        buf[nx + k + N_CORNERS:] = self._wdot
        return self.W @ buf

    def push(self, u: Sequence[float]) -> None:
        """Record the forces commanded this sample (they act tau later)."""
        if not self.n:
            return
        n, pos = self.n, self._pos
        self._ring[pos] = u
        self._ring[pos + n] = u
        self._pos = pos + 1 if pos + 1 < n else 0


class FullCarControl:
    """Controller I (tau > 0) or II (tau = 0) on the full car: one estimator and predictor for
    the car, one SMC law per corner (module doc).

    laws: four ControlLaw instances built with ``predictor='external'`` (their ``tau`` sets
    the prediction horizon); damper: BinghamParams; beliefs: four lag lines of the coil
    current (objects with push(current), step() -> current, and ``lag``).

    Per sample the estimator update, the corner projection and the prediction are one
    matrix product (``fused``, one matrix per ring position, so the ring of the four dampers'
    commanded forces stays a plain circular buffer): on
        q = [xa (18), u_prev, w_prev, u, w (4 each), z (12), ring (4 n, by slot), w' (4)]
    it gives [xa[k|k] (18), corner states of x[k|k] (16), predicted corner states (16)].
    It equals FullCarEstimator.step followed by FullCarPredictor.predict (tested)."""

    def __init__(self, laws: Sequence, damper, beliefs: Sequence, params: FullCarParams | None = None,
                 dt: float = 0.002, noise: EstimatorNoise | None = None, wdot_filter_s: float = 0.01) -> None:
        from controllers.laws.base import Measurement

        self._Measurement = Measurement
        self.laws = list(laws)
        self.damper = damper
        self.beliefs = list(beliefs)
        self.dt = dt
        self.estimator = FullCarEstimator(params, cs=damper.cs, dt=dt, noise=noise)
        tau = float(getattr(self.laws[0], "tau", 0.0))
        self.predictor = FullCarPredictor(self.estimator.mats, dt, round(tau / dt), wdot_filter_s)
        self.n = self.predictor.n
        self._wdot_gain = dt / (dt + wdot_filter_s)
        self.fused = self._fuse()
        self.reset()

    def _fuse(self) -> list[np.ndarray]:
        est, pred = self.estimator, self.predictor
        MN = est._MN  # (18, 46) on [xa, v_prev, v, z]
        nx = est.n
        n = pred.n
        n_in = MN.shape[1] + 4 * n + 4
        w_cols = slice(MN.shape[1] - 12 - 4, MN.shape[1] - 12)  # w of v = [u, w] at sample k
        base = np.zeros((18 + 16 + 16, n_in))
        base[:18, :MN.shape[1]] = MN
        base[18:34, :MN.shape[1]] = est.Z @ MN[:nx]
        if not n:
            base[34:50] = base[18:34]
            return [base]
        W = pred.W  # (16, 14 + 4 n + 8) on [x, ring oldest first, w, w']
        wx = W[:, :nx]
        wu = [W[:, nx + 4 * j:nx + 4 * j + 4] for j in range(n)]
        ww = W[:, nx + 4 * n:nx + 4 * n + 4]
        wwd = W[:, nx + 4 * n + 4:]
        base[34:50, :MN.shape[1]] = wx @ MN[:nx]
        base[34:50, w_cols] += ww
        base[34:50, n_in - 4:] = wwd
        ring0 = MN.shape[1]
        out = []
        for p in range(n):  # p: the slot the next force goes to = the oldest slot
            m = base.copy()
            for s in range(n):
                m[34:50, ring0 + 4 * s:ring0 + 4 * s + 4] = wu[(s - p) % n]
            out.append(m)
        return out

    def reset(self) -> None:
        self.estimator.reset()
        self.predictor.reset()
        for law in self.laws:
            law.reset()
        self._xa = [0.0] * 18
        self._v_prev: list[float] | None = None
        self._ring = [0.0] * (4 * max(self.n, 1))
        self._pos = 0
        self._w_prev: list[float] | None = None
        self._wdot = [0.0] * 4
        self._est = [0.0] * 16
        self.last_prediction = [0.0] * 16

    def _u_belief(self) -> list[float]:
        est = self._est
        out = []
        for i, b in enumerate(self.beliefs):
            f = self.damper.coulomb_force(b.step())
            v = est[4 * i + 3]
            out.append(f if v > 0.0 else (-f if v < 0.0 else 0.0))
        return out

    def _estimate(self, meas: Sequence[Sequence[float]], u: list[float]) -> list[float]:
        """The fused update: xa, corner estimates and predictions from this sample."""
        w = [m[3] for m in meas]
        wp = self._w_prev
        if wp is not None:
            g, r, wd = self._wdot_gain, 1.0 / self.dt, self._wdot
            self._wdot = [wd[i] + g * ((w[i] - wp[i]) * r - wd[i]) for i in range(4)]
        self._w_prev = w
        v = u + w
        q = (self._xa + (v if self._v_prev is None else self._v_prev) + v
             + [m[0] for m in meas] + [m[1] for m in meas] + [m[2] for m in meas]
             + (self._ring if self.n else []) + self._wdot)
        out = (self.fused[self._pos] @ np.array(q)).tolist()
        if out[0] != out[0] or not math.isfinite(sum(out)):
            raise ValueError("full-car estimator input is NaN or infinite")
        self._v_prev = v
        self._xa = out[:18]
        self._est = out[18:34]
        self.last_prediction = out[34:50]
        return out

    def _push(self, forces: list[float]) -> None:
        if not self.n:
            return
        p = self._pos
        self._ring[4 * p:4 * p + 4] = forces
        self._pos = p + 1 if p + 1 < self.n else 0

    def step(self, meas: Sequence[Sequence[float]]):
        """One RUN sample. meas: 4 x (body_accel, deflection, tyre_load, post_disp).
        Returns (currents [4], commanded forces [4], corner estimates x[k|k] [4 tuples])."""
        out = self._estimate(meas, self._u_belief())
        Meas = self._Measurement
        currents, forces = [], []
        for i, law in enumerate(self.laws):
            m = meas[i]
            u, current = law.step(Meas(m[0], m[1], m[3], m[2]), out[34 + 4 * i:38 + 4 * i])
            self.beliefs[i].push(current)
            currents.append(current)
            forces.append(u)
        self._push(forces)
        e = self._est
        return currents, forces, [tuple(e[4 * i:4 * i + 4]) for i in range(4)]

    def passive(self, meas: Sequence[Sequence[float]] | None, currents: Sequence[float]):
        """A sample outside RUN (fixed currents): keep estimator, predictor ring and beliefs true."""
        u = self._u_belief()
        if meas is None:  # a missing sample: the estimator's predict-only step, posts held
            est = self.estimator
            est.xa = np.array(self._xa)
            est._v_prev = None if self._v_prev is None else np.array(self._v_prev)
            est.predict_only(None, np.array(u))
            self._xa = est.xa.tolist()
            self._v_prev = None if est._v_prev is None else est._v_prev.tolist()
            self._est = est.corner_states.tolist()
        else:
            self._estimate(meas, u)
        e = self._est
        forces = []
        for i, b in enumerate(self.beliefs):
            b.push(currents[i])
            f = self.damper.coulomb_force(currents[i])
            v = e[4 * i + 3]
            forces.append(f if v > 0.0 else (-f if v < 0.0 else 0.0))
        self._push(forces)
        return [tuple(e[4 * i:4 * i + 4]) for i in range(4)]
