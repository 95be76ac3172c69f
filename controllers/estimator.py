"""Per-corner Kalman estimator of the quarter-car state (eq. 4.34) from what the rig measures.

Model. The quarter car of eq. 4.34, x' = A x + B u + E w, state
x = [x2, x2-x1, x2', x2'-x1'] (m, m, m/s, m/s), discretised at the loop's sample time dt
(default 2 ms, 500 Hz). Known inputs, supplied by the loop each sample:
  - u [N]: the controllable damper force as the loop believes it acts now (its lagged
    estimate: lag model + Bingham force with the estimated sign of v);
  - w = x0 [m]: the post displacement measured in the same DAQ sample (DAQ_POST).
Hold on [u, w] between samples (`hold`): "foh" (default; inputs linear between this and the
next sample, so the prediction to sample k uses [u, w] of samples k-1 and k) or "zoh" (held
at sample k-1's values, as the issue first asked). FOH halves the velocity error on a random
road, because the post moves ~0.2 mm within a sample and kt turns that into ~40 N.

Force error state. The loop's u is wrong by d = u_true - u: lag-model error and, near v = 0,
a sign error worth up to 2 F_MR. The accelerometer sees the true force (x2'' = ... - u_true/m2),
so the filter carries d as a fifth state, a first-order Markov process with time constant
force_error_time (10 ms) and driving noise force_error (300 N per sample, stationary std
~520 N). The body accelerometer then measures d directly (D1 d); without this state, an
inconsistent Q (force noise in the dynamics but none in the accelerometer row) doubled the
velocity error. `damper_force` gives the estimated u_true = u + d.

    xa = [x, d],  xa[k] = Fa xa[k-1] + Ga [u, w][k-1] + Ga1 ([u, w][k] - [u, w][k-1]) + noise
    Fa = [[F, g_u], [0, rho]],  F = e^(A dt),  g_u = G[:, 0],  rho = e^(-dt / force_error_time)

Measurement model, z = Ha xa + J [u, w] + v (one DAQ sample; DBC resolution in brackets):
  - body acceleration x2'' [m/s^2] (0.02): row 1 of C in eq. 4.34, with D1 = -1/m2 on u + d
    (the chapter prints +1/m2; it must agree with B);
  - suspension deflection x2-x1 [m] (0.05 mm): [0, 1, 0, 0, 0];
  - dynamic tyre load Ft = kt (x0 - x1) [N] (1 N), positive when the post compresses the
    tyre more than statically: [-kt, kt, 0, 0, 0] xa + kt w (x1 - x0 = x2 - (x2-x1) - x0).
With x0 known, the tyre load fixes x1 and, with the deflection, the absolute x2. The rig has
no velocity sensor: x2' and x2'-x1' are estimated (accelerometer and model).

Noise covariances (EstimatorNoise; defaults and why):
  - R = diag(sigma^2), sigma one DBC count per channel (0.02 m/s^2, 0.05 mm, 1 N): the
    quantisation alone is count/sqrt(12); one count also covers the analogue noise a DAQ of
    that resolution is built for. Channels independent.
  - Q: sF = 5 N on the damper path (g_u; residual, the force error state carries the rest);
    sT = 10 N on the wheel (G[:, 1] / kt, a force on m1): the post resolution 0.05 mm times
    kt is 9 N, and the FOH leaves little of the within-sample road motion; force_error as
    above. The estimate is insensitive to factors of ~2 on force_error and its time constant.
Measured in tests/test_estimator_kalman.py (MR damper with lag and sign errors, grade-B road,
DBC noise): RMS error / RMS of x2 ~0.5 %, x2-x1 ~0.8 %, x2' ~2-3 %, x2'-x1' ~3-4 %.

Two implementations with the same API (step / predict_only / damper_force):
  1. CornerKalman: the generic time-varying filter, filterpy.kalman.KalmanFilter.
  2. SteadyStateEstimator: the converged gain, precomputed from scipy.linalg.solve_discrete_are
     (a-priori P of the filter DARE; update gain K = P H' (H P H' + R)^-1, which is filterpy's
     K, not control.dlqe's predictor gain F K), predict and update folded into one affine map
     stepped in plain Python floats (~2 us).
Per sample k (measurement z[k], inputs u[k], w[k]):
    xa[k|k-1] = Fa xa[k-1|k-1] + Ga [u, w][k-1] + Ga1 ([u, w][k] - [u, w][k-1])     (predict)
    xa[k|k]   = xa[k|k-1] + K (z[k] - Ha xa[k|k-1] - J [u, w][k])                   (update)
and step() returns the first four entries of xa[k|k]. A missing DAQ sample:
predict_only(u, x0=None) predicts (holding the last x0 if none is given) and returns
x[k|k-1]; the next good sample corrects it (the generic filter's P has grown, so its gain is
larger for a while; the steady-state filter keeps its gain). One instance per corner.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from controllers.checks import Rule, checked, finite_positive
from controllers.discrete import foh
from controllers.models import QuarterCarModel, quarter_car
from controllers.params import DEFAULT_DAMPER, BinghamParams, QuarterCarParams, damper_preset

MEASUREMENTS = ("body_accel", "deflection", "tyre_load")
DEFAULT_DT = 0.002
HOLDS = ("zoh", "foh")
DEFAULT_HOLD = "foh"
N_STATES = 5  # quarter-car state + damper force error


@dataclass(frozen=True)
@checked(Rule(finite_positive, "estimator noise {name} must be finite and > 0, got {value}"))
class EstimatorNoise:
    """Noise parameters (see the module docstring for why these values).

    accel [m/s^2], deflection [m], tyre_load [N]: measurement noise std, one DBC count each.
    force [N]: residual damper-force noise held over a sample; tyre_force [N]: wheel force
    noise held over a sample; force_error [N]: driving noise of the force error state per
    sample; force_error_time [s]: its correlation time.
    """

    accel: float = 0.02
    deflection: float = 0.05e-3
    tyre_load: float = 1.0
    force: float = 5.0
    tyre_force: float = 10.0
    force_error: float = 300.0
    force_error_time: float = 0.010


@dataclass(frozen=True)
class DiscreteCorner:
    """Augmented discrete corner: xa+ = F xa + G [u, w] + G1 d[u, w]; z = H xa + J [u, w].

    xa = [x2, x2-x1, x2', x2'-x1', d]; Q and R are the process and measurement covariances.
    """

    F: np.ndarray
    G: np.ndarray
    G1: np.ndarray
    H: np.ndarray
    J: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt: float
    hold: str


def discretise(
    model: QuarterCarModel, dt: float = DEFAULT_DT, noise: EstimatorNoise | None = None, hold: str = DEFAULT_HOLD
) -> DiscreteCorner:
    """Discretise eq. 4.34 on [u, w], add the force error state, build H, J, Q, R (module doc).

    hold "zoh": G1 = 0; "foh": inputs linear over the sample (exact for ramps).
    """
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"sample time must be finite and > 0 s, got {dt}")
    if hold not in HOLDS:
        raise ValueError(f"unknown hold {hold!r}; known: {', '.join(HOLDS)}")
    noise = noise or EstimatorNoise()
    n = model.A.shape[0]
    F4, G4, G14 = foh(model.A, np.hstack([model.B, model.E]), dt)
    if hold != "foh":
        G14 = np.zeros_like(G4)
    rho = math.exp(-dt / noise.force_error_time)
    F = np.zeros((n + 1, n + 1))
    F[:n, :n] = F4
    F[:n, n] = G4[:, 0]  # the force error acts like u, held over the sample
    F[n, n] = rho
    G = np.vstack([G4, np.zeros((1, 2))])
    G1 = np.vstack([G14, np.zeros((1, 2))])
    kt = model.params.kt
    d1 = model.D1[0, 0]
    H = np.array(
        [
            [*model.C[0], d1],
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [-kt, kt, 0.0, 0.0, 0.0],
        ]
    )
    J = np.array([[d1, 0.0], [0.0, 0.0], [0.0, kt]])
    g_force = G[:, [0]]
    g_tyre = G[:, [1]] / kt
    Q = noise.force**2 * (g_force @ g_force.T) + noise.tyre_force**2 * (g_tyre @ g_tyre.T)
    Q[n, n] += noise.force_error**2
    R = np.diag([noise.accel**2, noise.deflection**2, noise.tyre_load**2])
    return DiscreteCorner(F=F, G=G, G1=G1, H=H, J=J, Q=Q, R=R, dt=float(dt), hold=hold)


def steady_state_gain(corner: DiscreteCorner) -> tuple[np.ndarray, np.ndarray]:
    """(K, P): the converged update gain (filterpy's convention) and the a-priori covariance.

    P solves the filter DARE  P = F P F' - F P H' (H P H' + R)^-1 H P F' + Q
    (scipy's solve_discrete_are with a = F', b = H'); K = P H' (H P H' + R)^-1.
    """
    P = scipy.linalg.solve_discrete_are(corner.F.T, corner.H.T, corner.Q, corner.R)
    S = corner.H @ P @ corner.H.T + corner.R
    K = np.linalg.solve(S.T, (P @ corner.H.T).T).T
    return K, P


def corner_model(damper: BinghamParams | str = DEFAULT_DAMPER, params: QuarterCarParams | None = None) -> QuarterCarModel:
    """The quarter car of eq. 4.34 with the damper's viscous cs in A (default: the
    `automotive` preset on Table 4.5's car). The estimators use this when given no model."""
    d = damper_preset(damper) if isinstance(damper, str) else damper
    return quarter_car(params, cs=d.cs)


def _build(model: QuarterCarModel | None, dt: float, noise: EstimatorNoise | None, hold: str) -> DiscreteCorner:
    return discretise(model if model is not None else corner_model(), dt, noise, hold)


def _nan_check(accel: float, deflection: float, tyre_load: float, x0: float, u: float) -> None:
    if accel != accel or deflection != deflection or tyre_load != tyre_load or x0 != x0 or u != u:
        raise ValueError("estimator input is NaN (use predict_only for a missing sample)")


class _CornerFilter:
    """What both corner filters are built from: the arguments below, discretised once into
    ``self.corner`` (a DiscreteCorner); each filter sets itself up from it in ``_start``."""

    def __init__(
        self,
        model: QuarterCarModel | None = None,
        dt: float = DEFAULT_DT,
        noise: EstimatorNoise | None = None,
        hold: str = DEFAULT_HOLD,
    ) -> None:
        self.corner = _build(model, dt, noise, hold)
        self._start(self.corner)

    def _start(self, c: DiscreteCorner) -> None:
        raise NotImplementedError


class CornerKalman(_CornerFilter):
    """Generic time-varying Kalman filter (filterpy.kalman.KalmanFilter) for one corner.

    model: quarter_car(...) of the corner (default corner_model(): Table 4.5 car with the
    automotive damper's cs; pass corner_model("chapter") for Table 4.5's cs 1317 N s/m); dt [s];
    noise: EstimatorNoise; hold "foh" or "zoh". The class attribute p0 [m^2] is the initial
    displacement variance (velocities 100 p0 [m^2/s^2], force error 1e4 N^2).
    step(...) returns x[k|k] = [x2, x2-x1, x2', x2'-x1'] as a numpy array.
    """

    p0: float = 1e-4

    def _start(self, c: DiscreteCorner) -> None:
        from filterpy.kalman import KalmanFilter

        p0 = self.p0
        kf = KalmanFilter(dim_x=N_STATES, dim_z=3, dim_u=4)
        kf.F = c.F.copy()
        kf.B = np.hstack([c.G - c.G1, c.G1])  # acts on [u_prev, w_prev, u, w]
        kf.H = c.H.copy()
        kf.Q = c.Q.copy()
        kf.R = c.R.copy()
        kf.x = np.zeros((N_STATES, 1))
        kf.P = np.diag([p0, p0, 100.0 * p0, 100.0 * p0, 1e4])
        self.kf = kf
        self._prev: tuple[float, float] | None = None

    @property
    def gain(self) -> np.ndarray:
        """The update gain of the last update (filterpy's K, 5x3)."""
        return self.kf.K

    @property
    def state(self) -> tuple[float, ...]:
        """The last estimate xa (5 floats: x2, x2-x1, x2', x2'-x1', force error d)."""
        return tuple(float(v) for v in self.kf.x[:, 0])

    def damper_force(self, u: float) -> float:
        """Estimated true controllable force u + d [N] for the loop's belief u."""
        return u + float(self.kf.x[4, 0])

    def _predict(self, u: float, w: float) -> None:
        u_prev, w_prev = self._prev if self._prev is not None else (u, w)
        self.kf.predict(u=np.array([[u_prev], [w_prev], [u], [w]]))
        self._prev = (u, w)

    def step(self, accel: float, deflection: float, tyre_load: float, x0: float, u: float) -> np.ndarray:
        """One DAQ sample: accel [m/s^2], deflection [m], tyre load [N], post x0 [m], u [N].

        Predicts to the sample, updates with it, returns x[k|k] (4 states). NaN in ->
        ValueError, state unchanged.
        """
        _nan_check(accel, deflection, tyre_load, x0, u)
        self._predict(u, x0)
        J = self.corner.J
        self.kf.update(np.array([[accel - J[0, 0] * u], [deflection], [tyre_load - J[2, 1] * x0]]))
        return self.kf.x[:4, 0].copy()

    def predict_only(self, u: float, x0: float | None = None) -> np.ndarray:
        """A missing sample: predict to it (x0 held if None) and return x[k|k-1] (4 states)."""
        _nan_check(0.0, 0.0, 0.0, 0.0 if x0 is None else x0, u)
        w = x0 if x0 is not None else (self._prev[1] if self._prev is not None else 0.0)
        self._predict(u, w)
        return self.kf.x[:4, 0].copy()


class SteadyStateEstimator(_CornerFilter):
    """Steady-state Kalman filter for one corner: fixed gain, plain-Python step (~2 us).

    Same arguments, API and ordering as CornerKalman, and the same estimates once the generic
    filter has converged; step(...) returns a tuple of 4 floats (x2, x2-x1, x2', x2'-x1').
    Predict and update are one precomputed affine map on xa = [x, d]:
        xa[k|k] = M xa[k-1|k-1] + N [u_prev, w_prev, u, w, accel, deflection, tyre_load]
    with M = (I - K H) F,  N = [(I - K H)(G - G1), (I - K H) G1 - K J, K].
    """

    def _start(self, c: DiscreteCorner) -> None:
        self.K, self.P = steady_state_gain(c)
        ikh = np.eye(N_STATES) - self.K @ c.H
        M = ikh @ c.F
        N = np.hstack([ikh @ (c.G - c.G1), ikh @ c.G1 - self.K @ c.J, self.K])
        self._rows = tuple(tuple(float(v) for v in row) for row in np.hstack([M, N]))
        self._prows = tuple(tuple(float(v) for v in row) for row in np.hstack([c.F, c.G - c.G1, c.G1]))
        self.state: tuple[float, ...] = (0.0,) * N_STATES
        self._prev: tuple[float, float] | None = None

    def reset(self, state: tuple[float, ...] = (0.0,) * N_STATES) -> None:
        """Set xa[k-1|k-1] (4 or 5 floats; default static equilibrium) and forget past inputs."""
        values = tuple(float(v) for v in state)
        if len(values) not in (4, N_STATES):
            raise ValueError(f"state needs 4 or 5 values, got {len(values)}")
        self.state = values + (0.0,) * (N_STATES - len(values))
        self._prev = None

    def damper_force(self, u: float) -> float:
        """Estimated true controllable force u + d [N] for the loop's belief u."""
        return u + self.state[4]

    def step(
        self, accel: float, deflection: float, tyre_load: float, x0: float, u: float
    ) -> tuple[float, float, float, float]:
        """One DAQ sample (units as CornerKalman.step); returns x[k|k] (4 floats).

        NaN in -> ValueError, state unchanged.
        """
        if accel != accel or deflection != deflection or tyre_load != tyre_load or x0 != x0 or u != u:
            _nan_check(accel, deflection, tyre_load, x0, u)
        a, b, c, d, e = self.state
        prev = self._prev
        up, wp = prev if prev is not None else (u, x0)
        r0, r1, r2, r3, r4 = self._rows
        s0 = (r0[0] * a + r0[1] * b + r0[2] * c + r0[3] * d + r0[4] * e + r0[5] * up + r0[6] * wp
              + r0[7] * u + r0[8] * x0 + r0[9] * accel + r0[10] * deflection + r0[11] * tyre_load)
        s1 = (r1[0] * a + r1[1] * b + r1[2] * c + r1[3] * d + r1[4] * e + r1[5] * up + r1[6] * wp
              + r1[7] * u + r1[8] * x0 + r1[9] * accel + r1[10] * deflection + r1[11] * tyre_load)
        s2 = (r2[0] * a + r2[1] * b + r2[2] * c + r2[3] * d + r2[4] * e + r2[5] * up + r2[6] * wp
              + r2[7] * u + r2[8] * x0 + r2[9] * accel + r2[10] * deflection + r2[11] * tyre_load)
        s3 = (r3[0] * a + r3[1] * b + r3[2] * c + r3[3] * d + r3[4] * e + r3[5] * up + r3[6] * wp
              + r3[7] * u + r3[8] * x0 + r3[9] * accel + r3[10] * deflection + r3[11] * tyre_load)
        s4 = (r4[0] * a + r4[1] * b + r4[2] * c + r4[3] * d + r4[4] * e + r4[5] * up + r4[6] * wp
              + r4[7] * u + r4[8] * x0 + r4[9] * accel + r4[10] * deflection + r4[11] * tyre_load)
        self.state = (s0, s1, s2, s3, s4)
        self._prev = (u, x0)
        return (s0, s1, s2, s3)

    def predict_only(self, u: float, x0: float | None = None) -> tuple[float, float, float, float]:
        """A missing sample: predict to it (x0 held if None) and return x[k|k-1] (4 floats)."""
        _nan_check(0.0, 0.0, 0.0, 0.0 if x0 is None else x0, u)
        prev = self._prev
        w = x0 if x0 is not None else (prev[1] if prev is not None else 0.0)
        up, wp = prev if prev is not None else (u, w)
        xa = self.state
        self.state = tuple(
            sum(r[i] * xa[i] for i in range(N_STATES)) + r[5] * up + r[6] * wp + r[7] * u + r[8] * w
            for r in self._prows
        )
        self._prev = (u, w)
        s = self.state
        return s[0], s[1], s[2], s[3]
