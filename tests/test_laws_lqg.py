"""LQG design of eq. 4.22-4.29 (controllers.lqg) and the lqg law."""
import numpy as np
import pytest

from controllers.laws import Measurement, make_law
from controllers.lqg import design_lqg, quarter_car_lqg_plant


@pytest.fixture(scope="module")
def plant():
    return quarter_car_lqg_plant()


def test_riccati_equations_and_gains(plant):
    p = plant
    R = p["R_acc"] + 1e-7
    Q0 = np.array([[1.0]])
    d = design_lqg(p["A"], p["B"], p["C"], p["D"], Q=p["Q"], Nc=p["Nc"], R=R, G=p["G"], Q0=Q0, R0=p["R0"])
    A, B, C, G, Pc, P = p["A"], p["B"], p["C"], p["G"], d.Pc, d.P
    S = Pc @ B + p["Nc"]
    res_c = A.T @ Pc + Pc @ A - S @ np.linalg.solve(R, S.T) + p["Q"]  # eq. 4.29 (with cross term)
    assert np.abs(res_c).max() < 1e-6 * np.abs(p["Q"]).max()
    np.testing.assert_allclose(d.Kc, np.linalg.solve(R, S.T), rtol=1e-8)  # eq. 4.28
    res_f = A @ P + P @ A.T - P @ C.T @ np.linalg.solve(p["R0"], C @ P) + G @ Q0 @ G.T  # eq. 4.26
    assert np.abs(res_f).max() < 1e-6 * max(1.0, np.abs(G @ G.T).max())
    np.testing.assert_allclose(d.Ki, P @ C.T @ np.linalg.inv(p["R0"]), rtol=1e-8)  # eq. 4.25
    assert np.all(d.regulator_poles.real < 0) and np.all(d.filter_poles.real < 0)
    cl = d.closed_loop(p["G"])
    assert np.all(np.linalg.eigvals(cl.A).real < 0)


def test_bad_inputs_are_one_line_value_errors(plant):
    p = plant
    with pytest.raises(ValueError):
        design_lqg(p["A"], p["B"], p["C"], Q=p["Q"], R=[[0.0]], Q0=[[1.0]], R0=p["R0"], G=p["G"])
    with pytest.raises(ValueError):
        design_lqg(p["A"][:3], p["B"], p["C"], Q=p["Q"], R=[[1.0]], Q0=[[1.0]], R0=p["R0"])
    with pytest.raises(ValueError) as exc:
        design_lqg(np.eye(2), np.zeros((2, 1)), np.eye(2), Q=np.eye(2), R=[[1.0]], Q0=np.eye(2), R0=np.eye(2))
    assert "\n" not in str(exc.value)


def test_lqg_law_is_minus_kc_on_state_and_post():
    law = make_law("lqg", actuator="ideal")
    kc = np.array(law.describe()["Kc"])
    x = (0.001, 0.002, 0.03, -0.05)
    u = law.update(Measurement(0.0, 0.002, 0.004, 0.0), x)
    assert u == pytest.approx(-(kc @ np.array([*x, 0.004])))
