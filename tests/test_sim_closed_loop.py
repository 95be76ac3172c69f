"""In-process closed loop (controllers.sim): numerics against linear theory, the lag, the
semi-active damper's passivity, and short versions of the issue's judging criteria."""
import math

import numpy as np
import pytest
import scipy.linalg

from controllers import delay, sim
from controllers.estimator import SteadyStateEstimator
from controllers.laws import make_law
from controllers.laws.base import ControlLaw
from controllers.lqg import quarter_car_lqg_plant
from controllers.models import quarter_car
from controllers.params import CHAPTER_DAMPER
from controllers.smc_design import design_smc


class _Const(ControlLaw):
    name = "const"

    def __init__(self, values, **common):
        super().__init__(**common)
        self.values, self.k = values, 0

    def _reset(self):
        self.k = 0

    def _wanted(self, m, x):
        v = self.values(self.k)
        self.k += 1
        return v


@pytest.fixture(scope="module")
def road10():
    return sim.random_input(10.0, seed=1)


def test_linear_passive_rms_matches_lyapunov():
    """Ideal actuator with zero force = the linear car with cs: RMS body acceleration and
    deflection against the stationary covariance of eq. 4.34 + the road filter eq. 4.17."""
    # Table 4.5's cs: well damped, so 60 s give a converged RMS (the automotive preset's
    # 100 N s/m leaves a body mode at zeta 0.02 whose RMS needs far longer records)
    p = quarter_car_lqg_plant(cs=CHAPTER_DAMPER.cs)
    X = scipy.linalg.solve_continuous_lyapunov(p["A"], -0.5 * p["G"] @ p["G"].T)  # S_w one-sided 1
    acc = math.sqrt(p["C"][0] @ X @ p["C"][0])
    r = sim.simulate(_Const(lambda k: 0.0, actuator="ideal", damper=CHAPTER_DAMPER),
                     sim.random_input(60.0, seed=4, skip=1.0), damper=CHAPTER_DAMPER,
                     lag=0.0, actuator="ideal").rms()
    assert r["body_accel"] == pytest.approx(acc, rel=0.08)
    assert r["deflection"] == pytest.approx(math.sqrt(X[1, 1]), rel=0.12)


def test_dead_time_delays_the_applied_force_exactly():
    law = _Const(lambda k: 500.0 if k >= 10 else 0.0, actuator="ideal")
    r = sim.simulate(law, sim.bump_input(0.2, height_m=0.0), lag=0.028, actuator="ideal")
    t_on = r.t[np.argmax(r.u > 250.0)]
    assert t_on == pytest.approx(10 * 0.002 + 0.028 + 0.0005, abs=1e-9)


def test_mr_damper_only_dissipates(road10):
    law = make_law("controller_i", gains="chapter")  # the worst-behaved gains: still passive
    r = sim.simulate(law, road10, lag=0.028)
    v = np.gradient(r.deflection, r.t)
    mask = np.abs(v) > 0.02
    assert np.all(r.u[mask] * v[mask] >= 0)
    assert np.count_nonzero(r.u[mask]) > 0.99 * np.count_nonzero(mask)
    d = law.damper
    assert np.all(np.abs(r.u) <= d.coulomb_force(d.i_max) + 1e-9)


def test_estimator_in_the_loop_tracks_full_state(road10):
    law = make_law("controller_i")
    full = sim.simulate(law, road10, lag=0.028).rms()["body_accel"]
    est = SteadyStateEstimator(quarter_car(cs=law.damper.cs))
    with_est = sim.simulate(make_law("controller_i"), road10, lag=0.028, estimator=est,
                            noise_std=(0.02, 5e-5, 1.0)).rms()["body_accel"]
    assert with_est == pytest.approx(full, rel=0.15)


def _rms(name, road, actuator, lag=0.028, damper="automotive"):
    from controllers.chapter_tables import _run

    return _run(name, actuator, damper, lag, road, "designed").rms()["body_accel"]


def test_ideal_actuator_controller_i_beats_passive_and_ii(road10):
    """Judging criterion, ideal force actuator, realistic damper, 28 ms, random road."""
    p = _rms("passive", road10, "mr")
    i = _rms("controller_i", road10, "ideal")
    ii = _rms("controller_ii", road10, "ideal")
    assert i <= 0.8 * p
    assert i < ii


def test_mr_damper_controller_i_improves_20_percent(road10):
    p = _rms("passive", road10, "mr")
    i = _rms("controller_i", road10, "mr")
    assert i <= 0.8 * p


def test_mr_damper_controller_i_beats_ii(road10):
    assert _rms("controller_i", road10, "mr") < _rms("controller_ii", road10, "mr")


def test_bump_settling_orders_i_ii_passive_with_mr_damper():
    """The realistic damper at 28 ms (issue criterion). With an ideal force actuator the
    skyhook reference (zeta 0.6) settles slower than the friction-damped passive car, so the
    order is only claimed through the MR damper."""
    from controllers.chapter_tables import _run

    bump = sim.bump_input(3.0)
    res = {n: _run(n, "mr", "automotive", 0.028, bump, "designed") for n in ("passive", "controller_i", "controller_ii")}
    band = 0.05 * res["passive"].peaks()["body_accel"]
    ts = {n: r.settling_time("body_accel", band) for n, r in res.items()}
    assert ts["controller_i"] < ts["controller_ii"] < ts["passive"]


def test_controller_ii_loses_stability_at_its_computed_margin():
    g = design_smc(tau=0.0)
    A0, b, k = delay.smc_loop(g, cs=400.0, controller="II")
    tau_star = delay.exact_margin(A0, b, k).tau
    road = sim.random_input(6.0, seed=2)
    law = lambda: make_law("smc", tau=0.0, gains=g, actuator="ideal")  # noqa: E731
    below = sim.simulate(law(), road, lag=0.85 * tau_star, actuator="ideal")
    above = sim.simulate(law(), road, lag=1.15 * tau_star, actuator="ideal")
    assert not below.diverged and below.rms()["body_accel"] < 1.0
    assert above.diverged
    # controller I with the same K stays stable well past II's margin (its own is ~130 ms)
    i = sim.simulate(make_law("controller_i", tau=0.045, actuator="ideal", gains=design_smc(tau=0.028)),
                     road, lag=0.045, actuator="ideal")
    assert not i.diverged and i.rms()["body_accel"] < 1.0
