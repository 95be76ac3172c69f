"""Full-car controller I/II (controllers.vehicle): the 7-DOF estimator tracks the coupled car,
the predictor gives the state tau ahead from all four dampers' command histories, the fused
per-sample product equals estimator + predictor, and the rig builds it on the full plant."""
from __future__ import annotations

import numpy as np

from controllers.lag import LagLine
from controllers.laws import make_law
from controllers.params import FullCarParams, LagParams, damper_preset
from controllers.vehicle import (
    FullCarControl,
    FullCarEstimator,
    FullCarPredictor,
    _discretise,
    full_car_matrices,
)
from rig.loop.control import FullCarController, build_controls, corner_params, fingerprint

DT = 0.002
DAMPER = damper_preset("automotive")


def _simulate(n_steps, rng, delay=0):
    """The 7-DOF car (u convention) driven by random ramps on the posts and random forces that
    act `delay` samples after they are commanded (ZOH). Returns states, posts, commands."""
    mats = full_car_matrices(FullCarParams(), DAMPER.cs)
    Phi, G0, G1 = _discretise(mats.A, np.hstack([mats.Bu, mats.Ew]), DT)
    x = np.zeros(14)
    xs, ws, us = [x.copy()], [], []
    w = np.zeros(4)
    slope = rng.normal(0, 0.05, 4)
    cmd = rng.normal(0, 300.0, (n_steps + delay + 1, 4))
    for k in range(n_steps):
        if k % 50 == 0:
            slope = rng.normal(0, 0.05, 4)
        w_next = w + slope * DT
        acting = cmd[k - delay] if k >= delay else np.zeros(4)
        v0 = np.concatenate([acting, w])
        v1 = np.concatenate([acting, w_next])
        x = Phi @ x + G0 @ v0 + G1 @ (v1 - v0)  # force held, post a ramp over the sample
        xs.append(x.copy())
        ws.append(w.copy())
        us.append(acting)
        w = w_next
    ws.append(w.copy())
    return mats, np.array(xs), np.array(ws), cmd, np.array(us)


def _measure(mats, x, u, w):
    acc = mats.Hacc @ x + mats.Dacc @ u
    defl = mats.Hdef @ x
    tyre = mats.Htyre @ x + mats.kt * w
    return np.concatenate([acc, defl, tyre])


def test_full_car_estimator_tracks_the_coupled_car():
    rng = np.random.default_rng(1)
    mats, xs, ws, _cmd, us = _simulate(3000, rng)
    est = FullCarEstimator(FullCarParams(), cs=DAMPER.cs, dt=DT)
    errs, truth = [], []
    for k in range(1, 3000):
        z = _measure(mats, xs[k], us[k - 1], ws[k]) + rng.normal(0, 1, 12) * np.r_[[0.02] * 4, [5e-5] * 4, [1.0] * 4]
        c = est.step(z, ws[k], us[k - 1])
        if k > 500:
            errs.append(c - mats.Z @ xs[k])
            truth.append(mats.Z @ xs[k])
    errs, truth = np.array(errs), np.array(truth)
    # per corner: body velocity and relative velocity within a few % of their RMS
    for i in range(4):
        for j in (2, 3):
            col = 4 * i + j
            assert np.sqrt(np.mean(errs[:, col] ** 2)) < 0.05 * np.sqrt(np.mean(truth[:, col] ** 2)), (i, j)


def test_predictor_gives_the_state_tau_ahead_from_all_four_command_histories():
    n = 14
    rng = np.random.default_rng(2)
    mats, xs, ws, cmd, _us = _simulate(400, rng, delay=n)
    pred = FullCarPredictor(mats, DT, n, wdot_filter_s=0.0)
    worst = 0.0
    for k in range(400 - n):
        pred.observe_posts(ws[k])
        if k >= 60:
            z = pred.predict(xs[k], ws[k])
            true = mats.Z @ xs[k + n]
            # posts are ramps over 50-sample pieces; where the horizon stays in one piece the only
            # error is the predictor's midpoint (ZOH) treatment of the ramp against the FOH truth
            if (k % 50) + n < 50 and k % 50 > 1:
                worst = max(worst, float(np.max(np.abs(z - true) / (np.abs(true).max() + 1e-12))))
        pred.push(cmd[k])
    assert worst < 0.01
    # the coupling is real: a force at FL moves the predicted FR corner
    pred.reset()
    pred.push([1000.0, 0.0, 0.0, 0.0])
    z = pred.predict(np.zeros(14), np.zeros(4))
    assert abs(z[4 + 2]) > 1e-4  # FR body velocity


def _control(name="controller_i"):
    laws = [make_law(name, damper=DAMPER, dt=DT, params=corner_params("full", c), predictor="external")
            for c in ("FL", "FR", "RL", "RR")]
    beliefs = [LagLine(LagParams(), DT, 0.5) for _ in range(4)]
    return FullCarControl(laws, DAMPER, beliefs, FullCarParams(), dt=DT)


def test_fused_step_equals_estimator_then_predictor():
    ctl = _control()
    assert ctl.n == 14
    est = FullCarEstimator(FullCarParams(), cs=DAMPER.cs, dt=DT)
    pred = FullCarPredictor(est.mats, DT, ctl.n)
    rng = np.random.default_rng(3)
    for _k in range(300):
        meas = [tuple(rng.normal(0, [0.5, 0.005, 200.0, 0.01])) for _ in range(4)]
        currents, forces, estimates = ctl.step(meas)
        # reference: the same believed forces the control used this sample
        z = np.array([m[0] for m in meas] + [m[1] for m in meas] + [m[2] for m in meas])
        w = np.array([m[3] for m in meas])
        u = np.array(ctl._v_prev[:4])
        c = est.step(z, w, u)
        pred.observe_posts(w)
        p = pred.predict(est.x, w)
        pred.push(forces)
        assert np.allclose(c, np.ravel(estimates), rtol=1e-9, atol=1e-12)
        assert np.allclose(p, ctl.last_prediction, rtol=1e-9, atol=1e-12)
        assert all(DAMPER.i_min <= i <= DAMPER.i_max for i in currents)


def test_controller_ii_on_the_full_car_does_not_predict():
    ctl = _control("controller_ii")
    assert ctl.n == 0
    meas = [(0.3, 0.002, 50.0, 0.004)] * 4
    ctl.step(meas)
    assert np.allclose(ctl.last_prediction, ctl._est, rtol=1e-12, atol=1e-15)


def test_rig_builds_the_full_car_controller_for_i_and_ii_on_the_full_plant_only():
    full_i = build_controls("I", plant="full")
    assert isinstance(full_i, FullCarController) and len(full_i) == 4
    assert full_i.control.n == 14 and full_i[0].law.predictor == "external"
    assert isinstance(build_controls("II", plant="full"), FullCarController)
    quarter = build_controls("I", plant="quarter")
    assert isinstance(quarter, list) and quarter[0].law.predictor == "exact"
    per_corner = build_controls("I", plant="full", law_options={"predictor": "quarter"})
    assert isinstance(per_corner, list) and per_corner[0].law.predictor == "exact"
    assert isinstance(build_controls("skyhook", plant="full"), list)
    fp = fingerprint(full_i)
    assert len(fp) == 4 and fp[0]["estimator"].startswith("full car")
    assert np.array(fp[0]["estimator_gain"]).shape == (18, 12)


def test_full_plant_run_through_the_rig_uses_the_full_car_controller(tmp_path):
    """A real run (plant process, CAN frames, lockstep) of controller I on the full plant."""
    from rig.logs.mcaplog import read_log
    from rig.loop.run import RunConfig, execute

    log = tmp_path / "full_I.mcap"
    s = execute(RunConfig(controller="I", plant="full", profile="random-road", duration=3.0, seed=4, log=str(log)))
    assert s["exit_reason"] == "completed" and s["frames"]["dropped"]["total"] == 0
    assert set(s["metrics"]) == {"FL", "FR", "RL", "RR"}
    fp = read_log(log).config["fingerprint"]
    assert fp[0]["estimator"].startswith("full car") and fp[0]["law"]["predictor"] == "external"
