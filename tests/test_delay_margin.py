"""Delay analysis: exact margin (analytic case, DDE simulation), LMI bound <= exact margin,
LMI design, and the SMC loop linearisation (factorisation of controller I's loop)."""
import math

import numpy as np
import pytest

from controllers import delay
from controllers.models import quarter_car
from controllers.smc_design import chapter_gains, design_smc


@pytest.mark.parametrize("a", [0.5, 1.0, 4.0])
def test_scalar_analytic_margin(a):
    """x' = -a x(t - tau): tau* = pi / (2 a)."""
    m = delay.exact_margin([[0.0]], [1.0], [-a])
    assert m.tau == pytest.approx(math.pi / (2 * a), rel=1e-9)
    assert m.omega == pytest.approx(a, rel=1e-9)


def test_no_crossing_means_infinite_and_unstable_means_zero():
    # x' = -2x - 1*x(t - tau): |T| = 1/|jw+2| < 1 always -> stable for every lag
    assert math.isinf(delay.exact_margin([[-2.0]], [1.0], [-1.0]).tau)
    m = delay.exact_margin([[1.0]], [1.0], [0.5])  # unstable at tau = 0
    assert m.tau == 0.0 and not m.stable_at_zero


SYSTEMS = {
    "scalar": (np.array([[0.0]]), np.array([1.0]), np.array([-1.0])),
    "double_integrator_pd": (np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0]), np.array([-1.0, -1.5])),
    "oscillator": (np.array([[0.0, 1.0], [-4.0, -0.4]]), np.array([0.0, 1.0]), np.array([-2.0, -1.0])),
    "quarter_skyhook": (quarter_car(cs=400.0).A, quarter_car(cs=400.0).B[:, 0], np.array([0.0, 0.0, 3036.0, 0.0])),
}


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_lmi_bound_below_exact_margin(name):
    A0, b, k = SYSTEMS[name]
    exact = delay.exact_margin(A0, b, k).tau
    lmi = delay.lmi_margin(A0, b.reshape(-1, 1), k, h_max=5.0, rel_tol=1e-2)
    assert lmi is not None and 0 < lmi <= exact * (1 + 1e-6)
    # and not absurdly conservative on these textbook cases
    assert lmi > 0.3 * exact


def test_lmi_rejects_beyond_exact_margin():
    A0, b, k = SYSTEMS["oscillator"]
    exact = delay.exact_margin(A0, b, k).tau
    assert not delay.lmi_stable(A0, b.reshape(-1, 1), k, 1.05 * exact)
    assert delay.lmi_margin([[1.0]], [[0.5]]) is None  # unstable at h = 0


def test_exact_margin_verified_by_simulation():
    """The smallest-margin loop here: controller II of the designed SMC (state [x, s])."""
    g = design_smc(tau=0.0, beta=34.0)  # the chapter's fast reaching rate: a margin of ~33 ms
    A0, b, k = delay.smc_loop(g, cs=400.0, controller="II")
    m = delay.exact_margin(A0, b, k)
    assert 0.02 < m.tau < 0.05
    A1 = np.outer(b, k)
    x_init = np.array([0.01, 0.0, 0.1, 0.0, 0.0])
    below = delay.simulate_dde(A0, A1, 0.93 * m.tau, 4.0, h=2e-4, x_init=x_init)
    above = delay.simulate_dde(A0, A1, 1.07 * m.tau, 4.0, h=2e-4, x_init=x_init)
    n = len(below)
    assert below[-n // 10:].max() < 0.5 * below[: n // 10].max()  # decays
    assert above[-n // 10:].max() > 2.0 * above[: n // 10].max()  # grows


def test_controller_i_loop_factorises():
    """Controller I's characteristic function with the ring buffer, the Gamma compensator and
    the reaching law equals (lambda + beta)/lambda (1 - K (lambda I - A)^-1 B e^{-lambda tau})."""
    g = chapter_gains()
    m = quarter_car(cs=1317.0)
    A, B = m.A, m.B[:, 0]
    G, K = np.array(g.G), np.array(g.K)
    gb = G @ B
    beta = g.beta + g.alpha / g.phi
    tau = 0.028
    for lam in (0.3 + 2j, -1.0 + 15j, 4.0 - 7j):
        P = np.linalg.solve(lam * np.eye(4) - A, B)
        # U = K X - beta/GB S, S = G X + GB (1 - e^{-lam tau})/lam U - G (A + B K) X / lam,
        # X = P e^{-lam tau} U  ->  1 - L(lam) = 0
        e = np.exp(-lam * tau)
        H = (K - beta / gb * (G - G @ (A + np.outer(B, K)) / lam)) @ P
        full = 1 + beta * (1 - e) / lam - e * H
        fact = (lam + beta) / lam * (1 - K @ P * e)
        assert full == pytest.approx(fact, rel=1e-9)


def test_lmi_design_certifies_and_exact_margin_agrees():
    m = quarter_car(cs=400.0)
    K = delay.lmi_design(m.A, m.B, 0.05)
    assert K is not None
    assert delay.lmi_stable(m.A, m.B, K, 0.05)
    assert delay.exact_margin(m.A, m.B[:, 0], K).tau >= 0.05


def test_chapter_gains_margins_vs_chapter_32ms():
    """The chapter reports a critical lag of 32 ms for its gains; in the faithful model the chapter's
    K is almost no feedback (controller I: stable for every lag), and the loop that loses
    stability is controller II's through the reaching law."""
    g = chapter_gains()
    A0, b, k = delay.smc_loop(g, cs=1317.0, controller="I")
    assert math.isinf(delay.exact_margin(A0, b, k).tau)
    A0, b, k = delay.smc_loop(g, cs=1317.0, controller="II")
    assert delay.exact_margin(A0, b, k).tau == pytest.approx(0.0458, abs=0.001)


def test_predictor_mismatch_margin_verified_by_simulation():
    """Controller I (exact predictor) with its window fixed at 28 ms: stable at 0.9x the
    computed largest plant lag, unstable at 1.1x (ideal actuator, random road)."""
    from controllers import sim
    from controllers.chapter_tables import _stable
    from controllers.laws import make_law
    from controllers.params import AUTOMOTIVE_DAMPER

    g = design_smc(damper=AUTOMOTIVE_DAMPER, tau=0.028)
    mm = delay.predictor_mismatch_margin(g, 0.028, cs=AUTOMOTIVE_DAMPER.cs)
    assert 0.05 < mm.upper < 1.0 and mm.lower == 0.0
    road = sim.random_input(8.0, seed=0)
    stable = {}
    for factor in (0.9, 1.1):
        law = make_law("smc", damper=AUTOMOTIVE_DAMPER, actuator="ideal", tau=0.028, gains=g)
        stable[factor] = _stable(sim.simulate(law, road, lag=factor * mm.upper, actuator="ideal"))
    assert stable == {0.9: True, 1.1: False}
