"""controllers.stepper.QuarterCarStepper: the one quarter-car stepper of the in-process
simulations (controllers.sim one car, controllers.design.ga_lqg a batch)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate

from controllers.design.ga_lqg import Structure, quarter_car_418
from controllers.models import quarter_car
from controllers.params import QuarterCarParams
from controllers.stepper import QuarterCarStepper

H = 0.0005


def _cars(n: int):
    """n quarter cars of eq. 4.34 with different masses and springs (A, Bu, Bw)."""
    cars = []
    for i in range(n):
        m = quarter_car(QuarterCarParams(ks=12000.0 + 3000.0 * i, m1=30.0 + 4.0 * i), cs=900.0 + 200.0 * i)
        cars.append((m.A, m.B[:, 0], m.E[:, 0]))
    return cars


def test_batch_steps_each_car_as_if_alone():
    """A batch of 3 cars (numpy, state (3, 4)) gives what 3 one-car steppers (floats) give, to
    rounding, with per-car forces and one road input for all."""
    cars = _cars(3)
    batch = QuarterCarStepper(np.stack([c[0] for c in cars]), np.stack([c[1] for c in cars]),
                              np.stack([c[2] for c in cars]), H)
    singles = [QuarterCarStepper(A, Bu, Bw, H) for A, Bu, Bw in cars]
    assert batch.batched and batch.size == 3 and not singles[0].batched and singles[0].size == 1
    rng = np.random.default_rng(4)
    xb = batch.zero()
    xs = [s.zero() for s in singles]
    peak = np.zeros(3)
    for _ in range(400):
        w = float(rng.normal(0.0, 0.01))
        u = rng.normal(0.0, 300.0, 3)
        xb = batch.step(xb, u, w)
        xs = [s.step(x, float(ui), w) for s, x, ui in zip(singles, xs, u)]
        peak = np.maximum(peak, np.abs(xb[:, 1]))
    for i in range(3):
        assert np.allclose(xb[i], xs[i], rtol=1e-12, atol=1e-15)
    assert np.min(peak) > 1e-4  # every car moved


def test_step_is_the_exact_zoh_of_the_continuous_car():
    """Stepping held inputs reproduces the continuous solution of x' = A x + Bu u + Bw w
    (solve_ivp, tight tolerances) at every step, and free + force is step."""
    A, Bu, Bw = _cars(1)[0]
    st = QuarterCarStepper(A, Bu, Bw, H)
    u_of = [200.0 * np.sin(0.05 * k) for k in range(200)]
    w_of = [0.02 * np.cos(0.03 * k) for k in range(200)]
    x = st.zero()
    y = np.zeros(4)
    for k in range(200):
        xf = st.free(x, w_of[k])
        x_next = st.step(x, u_of[k], w_of[k])
        assert st.force(xf, u_of[k]) == x_next
        x = x_next
        sol = scipy.integrate.solve_ivp(lambda t, z, k=k: A @ z + Bu * u_of[k] + Bw * w_of[k], (0.0, H), y,
                                        method="DOP853", rtol=1e-12, atol=1e-15)
        y = sol.y[:, -1]
        assert np.allclose(x, y, rtol=1e-8, atol=1e-12)
    assert abs(x[1]) > 1e-4


def test_the_ga_lqg_state_works_too():
    """Eq. 4.18's car (state [x1-x0, x2-x1, x1', x2'], road velocity input) in a batch of 2:
    a constant road velocity moves the tyre deflection x1-x0 of both, the softer tyre more."""
    ms = [quarter_car_418(Structure(kt=kt)) for kt in (100000.0, 200000.0)]
    st = QuarterCarStepper(np.stack([m["A"] for m in ms]), np.stack([m["B"][:, 0] for m in ms]),
                           np.stack([m["G"][:, 0] for m in ms]), 0.002)
    x = st.zero()
    for _ in range(20):
        x = st.step(x, np.zeros(2), 0.1)
    assert x[0, 0] < x[1, 0] < 0.0  # the post rises: x1 - x0 < 0, more on the softer tyre


def test_not_a_quarter_car_is_refused():
    with pytest.raises(ValueError, match="4 states"):
        QuarterCarStepper(np.eye(3), np.ones(3), np.ones(3), H)
