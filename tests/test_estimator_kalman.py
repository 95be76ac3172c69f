"""Per-corner Kalman estimator: exactness, gains, error against simulated truth, missing samples.

Truth is a finer-step simulation (5 substeps per 2 ms sample) of eq. 4.34 with an MR damper
(automotive preset) whose current follows a first-order lag and whose force sign follows the
TRUE relative velocity, driven by the filtered-white-noise road of eq. 4.17 (grade B, 70 km/h).
The loop's force belief uses the lagged current and the ESTIMATED velocity sign, so it is
wrong near v = 0, as on the rig. Sensors: Gaussian noise of one DBC count, then quantised to
the DBC resolution (0.02 m/s^2, 0.05 mm, 1 N; post x0 0.05 mm).
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controllers.bingham import BinghamInverse
from controllers.estimator import (
    CornerKalman,
    EstimatorNoise,
    SteadyStateEstimator,
    discretise,
    steady_state_gain,
)
from controllers.models import quarter_car
from controllers.params import DAMPER_PRESETS

DAMPER = DAMPER_PRESETS["automotive"]
MODEL = quarter_car(cs=DAMPER.cs)
DT = 0.002
SETTLE = 250  # samples ignored while the filters converge from rest

# Tolerances on RMS error / RMS of the truth over a 6 s run (measured ~0.5 %, ~0.8 %, ~2.5 %, ~3.5 %).
TOLERANCE = {"body_disp": 0.02, "deflection": 0.02, "body_vel": 0.06, "deflection_rate": 0.08}


def _substep(h: float):
    n = 4
    block = np.zeros((n + 2, n + 2))
    block[:n, :n] = MODEL.A * h
    block[:n, n:] = np.hstack([MODEL.B, MODEL.E]) * h
    phi = scipy.linalg.expm(block)
    return phi[:n, :n], phi[:n, n:]


def simulate(estimators, n_samples=3000, sub=5, seed=3, drop=()):
    """Run truth + estimators.

    Returns (truth [N,4], {name: estimates [N,4], name+"_force": damper_force [N]},
    deflection measurements [N], forces [N,2] = (true u, the loop's belief) for the first).
    """
    rng = np.random.default_rng(seed)
    h = DT / sub
    Ff, Gf = _substep(h)
    speed, gq, n0, f0 = 70 / 3.6, 64e-6, 0.1, 0.1  # eq. 4.17, grade B
    inv = BinghamInverse(DAMPER)
    x = np.zeros(4)
    x0 = 0.0
    current = 0.0  # true (lagged) coil current
    belief = 0.0  # the loop's model of the lagged current
    target = 0.0
    kt = MODEL.params.kt

    def meas(value, res):
        return float(np.round((value + rng.normal(0.0, res)) / res) * res)

    truth, deflections, forces = [], [], []
    out = {key: [] for name in estimators for key in (name, name + "_force")}
    for k in range(n_samples):
        u_true = DAMPER.coulomb_force(current) * np.sign(x[3])
        accel = MODEL.C[0] @ x + MODEL.D1[0, 0] * u_true
        z = (meas(accel, 0.02), meas(x[1], 0.05e-3), meas(kt * (x0 - (x[0] - x[1])), 1.0), meas(x0, 0.05e-3))
        est = None
        for name, e in estimators.items():
            u_belief = DAMPER.coulomb_force(belief) * np.sign(e.state[3])
            r = e.predict_only(u_belief) if k in drop else e.step(*z, u_belief)
            out[name].append(np.asarray(r, dtype=float))
            out[name + "_force"].append(e.damper_force(u_belief))
            if est is None:
                est = r
                forces.append((u_true, u_belief))
        truth.append(x.copy())
        deflections.append(z[1])
        target = inv(2500.0 * est[2], est[3])  # skyhook on the estimate, 2500 N s/m
        belief += (target - belief) * DT / 0.015
        for _ in range(sub):
            x0 += -2 * np.pi * f0 * speed * x0 * h + 2 * np.pi * n0 * np.sqrt(gq * speed * h) * rng.normal()
            current += (target - current) * h / 0.015
            u = DAMPER.coulomb_force(current) * np.sign(x[3])
            x = Ff @ x + Gf @ np.array([u, x0])
    return np.array(truth), {k: np.array(v) for k, v in out.items()}, np.array(deflections), np.array(forces)


def rel_rms_error(truth, est, start=SETTLE, stop=None):
    err = est[start:stop] - truth[start:stop]
    return np.sqrt((err**2).mean(0)) / np.sqrt((truth[start:stop] ** 2).mean(0))


@pytest.fixture(scope="module")
def run():
    return simulate({"steady": SteadyStateEstimator(MODEL), "generic": CornerKalman(MODEL)})


def test_measurement_model_matches_eq_4_34_outputs():
    c = discretise(MODEL)
    x = np.array([0.01, 0.004, -0.2, 0.3])
    u, w = 250.0, 0.003
    z = c.H @ np.append(x, 0.0) + c.J @ np.array([u, w])
    assert z[0] == pytest.approx(MODEL.C[0] @ x - u / MODEL.params.m2)  # D1 = -1/m2
    assert z[0] == pytest.approx(MODEL.A[2] @ x + MODEL.B[2, 0] * u)  # agrees with B
    assert z[1] == pytest.approx(0.004)
    x1 = x[0] - x[1]
    assert z[2] == pytest.approx(MODEL.params.kt * (w - x1))
    # the force error state enters the accelerometer like u (the true force is u + d)
    assert (c.H @ [0, 0, 0, 0, 100.0])[0] == pytest.approx(-100.0 / MODEL.params.m2)
    np.testing.assert_allclose(c.F[:4, 4], c.G[:4, 0])


def test_zoh_matches_python_control_and_foh_is_exact_for_ramps():
    import control

    c = discretise(MODEL, hold="zoh")
    d = control.c2d(control.ss(MODEL.A, np.hstack([MODEL.B, MODEL.E]), np.eye(4), 0), DT, "zoh")
    np.testing.assert_allclose(c.F[:4, :4], d.A, atol=1e-12)
    np.testing.assert_allclose(c.G[:4], d.B, atol=1e-12)
    assert not c.G1.any()
    # FOH: inputs ramping linearly over the sample, against a fine ZOH simulation
    f = discretise(MODEL, hold="foh")
    x = np.array([0.01, 0.002, 0.1, -0.3])
    start, end = np.array([100.0, 0.001]), np.array([900.0, 0.004])
    n = 2000
    Ff, Gf = _substep(DT / n)
    xf = x.copy()
    for i in range(n):
        xf = Ff @ xf + Gf @ (start + (end - start) * (i + 0.5) / n)
    xd = f.F @ np.append(x, 0.0) + f.G @ start + f.G1 @ (end - start)
    np.testing.assert_allclose(xd[:4], xf, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_noise_free_estimate_converges_to_truth_exactly(hold):
    """Truth from the estimator's own discrete model: the error must decay to round-off.

    This pins the ordering (predict with [u, w] of the previous and this sample, then update)
    and the feedthrough (D1 u on acceleration, kt w on tyre load).
    """
    c = discretise(MODEL, hold=hold)
    rng = np.random.default_rng(0)
    ss = SteadyStateEstimator(MODEL, hold=hold)
    kf = CornerKalman(MODEL, hold=hold)
    x = np.array([0.02, -0.01, 0.3, -0.5, 0.0])  # estimators start at 0
    prev = None
    for _ in range(1500):
        uw = np.array([rng.normal(0, 500.0), rng.normal(0, 0.01)])
        if prev is not None:
            x = c.F @ x + c.G @ prev + c.G1 @ (uw - prev)
        prev = uw
        z = c.H @ x + c.J @ uw
        e_ss = ss.step(z[0], z[1], z[2], uw[1], uw[0])
        e_kf = kf.step(z[0], z[1], z[2], uw[1], uw[0])
    np.testing.assert_allclose(e_ss, x[:4], atol=1e-9)
    np.testing.assert_allclose(e_kf, x[:4], atol=1e-9)
    assert abs(ss.state[4]) < 1e-6 and abs(kf.state[4]) < 1e-6  # no force error in this truth


def test_steady_state_gain_equals_converged_filterpy_gain():
    kf = CornerKalman(MODEL)
    for _ in range(3000):  # the gain does not depend on the data
        kf.step(0.0, 0.0, 0.0, 0.0, 0.0)
    K, P = steady_state_gain(kf.corner)
    np.testing.assert_allclose(kf.gain, K, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(kf.kf.P_prior, P, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(SteadyStateEstimator(MODEL).K, K)


def test_not_the_predictor_gain_of_dlqe():
    """control.dlqe returns the predictor gain F K; the estimator must hold the update gain K."""
    import control

    c = discretise(MODEL)
    K, _ = steady_state_gain(c)
    L, _, _ = control.dlqe(c.F, np.eye(5), c.H, c.Q, c.R)
    np.testing.assert_allclose(L, c.F @ K, rtol=1e-5, atol=1e-9)
    assert not np.allclose(L, K, rtol=1e-2)


def test_estimate_error_against_truth_with_dbc_noise(run):
    truth, est, deflections, _ = run
    for name in ("steady", "generic"):
        rel = rel_rms_error(truth, est[name])
        for i, key in enumerate(TOLERANCE):
            assert rel[i] < TOLERANCE[key], (name, key, rel)
    # the estimated deflection rate beats differencing the measured deflection
    naive = np.diff(deflections) / DT
    naive_err = np.sqrt(((naive[SETTLE:] - truth[SETTLE + 1 :, 3]) ** 2).mean())
    est_err = np.sqrt(((est["steady"][SETTLE:, 3] - truth[SETTLE:, 3]) ** 2).mean())
    assert est_err < 0.35 * naive_err
    # the two implementations agree once the generic one has converged
    np.testing.assert_allclose(est["steady"][2 * SETTLE :], est["generic"][2 * SETTLE :], atol=1e-7)


def test_missing_samples_predict_then_recover(run):
    truth_ok, est_ok, _, _ = run
    gap = range(1500, 1525)  # 50 ms without DAQ samples
    truth, est, _, _ = simulate({"steady": SteadyStateEstimator(MODEL), "generic": CornerKalman(MODEL)}, drop=set(gap))
    for name in ("steady", "generic"):
        err = np.abs(est[name] - truth)
        err_ok = np.abs(est_ok[name] - truth_ok)
        # during the gap the prediction drifts: its deflection error exceeds the normal one
        assert err[gap.stop - 5 : gap.stop, 1].mean() > 2 * err_ok[gap.stop - 5 : gap.stop, 1].mean()
        # and it stays bounded (a prediction, not a divergence): < 5 mm
        assert err[gap, 1].max() < 5e-3
        # recovery: from 100 ms after the gap the error is back within the normal tolerance
        rel = rel_rms_error(truth, est[name], start=gap.stop + 50)
        for i, key in enumerate(TOLERANCE):
            assert rel[i] < TOLERANCE[key], (name, key, rel)


def test_generic_covariance_grows_in_gap_and_shrinks_after():
    kf = CornerKalman(MODEL)
    for _ in range(500):
        kf.step(0.0, 0.0, 0.0, 0.0, 0.0)
    settled = np.trace(kf.kf.P)
    for _ in range(25):
        kf.predict_only(0.0)
    assert np.trace(kf.kf.P) > 10 * settled
    for _ in range(200):
        kf.step(0.0, 0.0, 0.0, 0.0, 0.0)
    assert np.trace(kf.kf.P) == pytest.approx(settled, rel=1e-3)


def test_missing_sample_holds_last_post_displacement():
    ss = SteadyStateEstimator(MODEL)
    for _ in range(300):
        ss.step(0.0, 0.0, 0.0, 0.01, 0.0)
    held = ss.predict_only(0.0)
    given = SteadyStateEstimator(MODEL)
    for _ in range(300):
        given.step(0.0, 0.0, 0.0, 0.01, 0.0)
    np.testing.assert_allclose(held, given.predict_only(0.0, 0.01))
    ss_moved = SteadyStateEstimator(MODEL)
    for _ in range(300):
        ss_moved.step(0.0, 0.0, 0.0, 0.01, 0.0)
    assert not np.allclose(ss_moved.predict_only(0.0, 0.05), held)


@pytest.mark.parametrize(
    "kwargs",
    [dict(dt=0.0), dict(dt=-0.002), dict(dt=float("nan")), dict(hold="cubic")],
)
def test_bad_construction_raises(kwargs):
    with pytest.raises(ValueError):
        SteadyStateEstimator(MODEL, **kwargs)
    with pytest.raises(ValueError):
        CornerKalman(MODEL, **kwargs)


@pytest.mark.parametrize("field", ["accel", "deflection", "tyre_load", "force", "tyre_force"])
def test_bad_noise_raises(field):
    with pytest.raises(ValueError):
        EstimatorNoise(**{field: 0.0})
    with pytest.raises(ValueError):
        EstimatorNoise(**{field: -1.0})


def test_damper_force_estimate_beats_the_belief(run):
    """The accelerometer sees the true force: u + d is closer to it than the loop's belief u."""
    _, est, _, forces = run
    u_true, belief = forces[SETTLE:, 0], forces[SETTLE:, 1]
    err_belief = np.sqrt(((belief - u_true) ** 2).mean())
    err_est = np.sqrt(((est["steady_force"][SETTLE:] - u_true) ** 2).mean())
    assert err_est < 0.5 * err_belief


@pytest.mark.parametrize("cls", [SteadyStateEstimator, CornerKalman])
@pytest.mark.parametrize("index", range(5))
def test_nan_input_raises_and_leaves_state_alone(cls, index):
    est = cls(MODEL)
    est.step(0.1, 0.001, 10.0, 0.002, 50.0)
    before = est.state
    args = [0.1, 0.001, 10.0, 0.002, 50.0]
    args[index] = float("nan")
    with pytest.raises(ValueError):
        est.step(*args)
    assert est.state == before
    with pytest.raises(ValueError):
        est.predict_only(float("nan"))
    assert est.state == before


def test_default_model_uses_the_default_damper():
    from controllers.estimator import corner_model

    assert SteadyStateEstimator().corner.F == pytest.approx(discretise(corner_model("automotive")).F)
    assert corner_model("chapter").cs == DAMPER_PRESETS["chapter"].cs
    assert corner_model().cs == DAMPER_PRESETS["automotive"].cs
