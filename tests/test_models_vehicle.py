"""Half car (eq. 4.1-4.3) and full car (eq. 4.54-4.61, Table 4.12) against hand derivation."""
import math

import control
import numpy as np
import pytest

from controllers.models import FULL_CAR_STATES, full_car, half_car, quarter_car
from controllers.params import FullCarParams, HalfCarParams, QuarterCarParams


def _row(model, state):
    """Row of A for the derivative of the named state."""
    return model.A[model.states.index(state)]


def test_half_car_matrices_match_eq_4_3():
    p = HalfCarParams()
    m = half_car(p)
    cf, cr, a, b = p.csf, p.csr, p.a, p.b
    # damping matrix as printed under eq. 4.3, X = [x2, theta, x1f, x1r]
    expected_c = np.array(
        [
            [cf + cr, -cf * a + cr * b, -cf, -cr],
            [-cf * a + cr * b, cf * a**2 + cr * b**2, cf * a, -cr * b],
            [-cf, cf * a, cf, 0.0],
            [-cr, -cr * b, 0.0, cr],
        ]
    )
    np.testing.assert_allclose(m.Cd, expected_c)
    kf, kr = p.ksf, p.ksr
    expected_k = np.array(
        [
            [kf + kr, -kf * a + kr * b, -kf, -kr],
            [-kf * a + kr * b, kf * a**2 + kr * b**2, kf * a, -kr * b],
            [-kf, kf * a, kf + p.ktf, 0.0],
            [-kr, -kr * b, 0.0, kr + p.ktr],
        ]
    )
    np.testing.assert_allclose(m.K, expected_k)
    np.testing.assert_allclose(m.M, np.diag([p.m2, p.i_pitch, p.m1f, p.m1r]))
    # road enters the wheels through the tyre stiffness; f pushes body up, wheel down
    assert m.E[m.states.index("x1_F_dot"), 0] == pytest.approx(p.ktf / p.m1f)
    assert m.B[m.states.index("x2_dot"), 0] == pytest.approx(1 / p.m2)
    assert m.B[m.states.index("theta_dot"), 0] == pytest.approx(-a / p.i_pitch)
    assert m.B[m.states.index("theta_dot"), 1] == pytest.approx(b / p.i_pitch)
    assert m.B[m.states.index("x1_R_dot"), 1] == pytest.approx(-1 / p.m1r)


def test_full_car_entries_by_hand_table_4_12():
    m = full_car()
    s = m.states.index
    assert m.states == FULL_CAR_STATES
    x2dd, phidd, thetadd, wadd = _row(m, "x2_dot"), _row(m, "phi_dot"), _row(m, "theta_dot"), _row(m, "x1_A_dot")
    # m2 x2'' = sum ks_i (x1i - x2i) + ... (eq. 4.54): 2*35000 + 2*38000 over 1500 kg
    assert x2dd[s("x2")] == pytest.approx(-(2 * 35000 + 2 * 38000) / 1500)
    assert x2dd[s("theta")] == pytest.approx((2 * 35000 * 1.4 - 2 * 38000 * 1.7) / 1500)  # -20.8
    assert x2dd[s("phi")] == pytest.approx(0.0, abs=1e-12)
    assert x2dd[s("x1_A")] == pytest.approx(35000 / 1500)
    assert x2dd[s("x2_dot")] == pytest.approx(-(2 * 1000 + 2 * 1100) / 1500)
    # roll (eq. 4.56): t ks / Ir with A (FL) and C (RL) on the positive side
    assert phidd[s("x1_A")] == pytest.approx(0.45 * 35000 / 460)
    assert phidd[s("x1_B")] == pytest.approx(-0.45 * 35000 / 460)
    assert phidd[s("x1_C")] == pytest.approx(0.45 * 38000 / 460)
    assert phidd[s("phi")] == pytest.approx(-(0.45**2) * (2 * 35000 + 2 * 38000) / 460)
    # pitch (eq. 4.55): rear forces times b, minus front forces times a
    assert thetadd[s("x1_C")] == pytest.approx(1.7 * 38000 / 2160)
    assert thetadd[s("x1_A")] == pytest.approx(-1.4 * 35000 / 2160)
    # wheel A (eq. 4.57)
    assert wadd[s("x1_A")] == pytest.approx(-(35000 + 190000) / 59)
    assert wadd[s("x2")] == pytest.approx(35000 / 59)
    assert wadd[s("theta")] == pytest.approx(-1.4 * 35000 / 59)
    assert wadd[s("phi")] == pytest.approx(0.45 * 35000 / 59)
    assert m.E[s("x1_A_dot"), 0] == pytest.approx(190000 / 59)
    # control inputs f_A: up on the body at A, down on wheel A
    assert m.B[s("x2_dot"), 0] == pytest.approx(1 / 1500)
    assert m.B[s("theta_dot"), 0] == pytest.approx(-1.4 / 2160)
    assert m.B[s("phi_dot"), 0] == pytest.approx(0.45 / 460)
    assert m.B[s("x1_A_dot"), 0] == pytest.approx(-1 / 59)
    # kinematic rows: derivative of x2 is x2_dot
    assert _row(m, "x2")[s("x2_dot")] == 1.0 and _row(m, "x1_D")[s("x1_D_dot")] == 1.0


def _keq(ks, kt):
    return ks * kt / (ks + kt)


def test_full_car_natural_frequencies_bounce_pitch_roll_wheel_hop():
    p = FullCarParams()
    f = full_car(p).natural_frequencies()
    kf, kr = _keq(p.ks_front, p.kt), _keq(p.ks_rear, p.kt)
    # body on the ride rates (wheel mass neglected): roll decouples, bounce and pitch couple
    roll = math.sqrt(2 * (kf + kr) * p.t**2 / p.i_roll) / (2 * math.pi)
    kb = np.array([[2 * (kf + kr), -2 * kf * p.a + 2 * kr * p.b], [-2 * kf * p.a + 2 * kr * p.b, 2 * (kf * p.a**2 + kr * p.b**2)]])
    bounce, pitch = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(np.diag([p.m2, p.i_pitch]), kb)).real)) / (2 * math.pi)
    hop_front = math.sqrt((p.ks_front + p.kt) / p.m1) / (2 * math.pi)
    hop_rear = math.sqrt((p.ks_rear + p.kt) / p.m1) / (2 * math.pi)
    assert f[0] == pytest.approx(roll, rel=0.01)  # ~1.17 Hz
    assert f[1] == pytest.approx(bounce, rel=0.01)  # ~1.41 Hz
    assert f[2] == pytest.approx(pitch, rel=0.01)  # ~1.89 Hz
    np.testing.assert_allclose(f[3:5], hop_front, rtol=0.01)  # ~9.8 Hz
    np.testing.assert_allclose(f[5:], hop_rear, rtol=0.01)  # ~9.9 Hz
    # the chapter's ranges: body 1-2 Hz, tyres 8-12 Hz (4.6.4)
    assert 1.0 < f[0] and f[2] < 2.0 and 8.0 < f[3] and f[-1] < 12.0
    # damped modes of A agree with the undamped ones at these light damping ratios
    wn = np.sort(np.abs(np.linalg.eigvals(full_car(FullCarParams(cs_front=0.0, cs_rear=0.0)).A))) / (2 * math.pi)
    np.testing.assert_allclose(wn[::2], f, rtol=1e-9)


def test_half_car_with_unit_distribution_coefficient_splits_into_quarter_cars():
    """eq. 4.2: with epsilon = 1, m2c = 0 and front/rear move independently (two quarter cars)."""
    base = HalfCarParams()
    p = HalfCarParams(**{**base.__dict__, "i_pitch": base.m2 * base.a * base.b})
    assert p.distribution_coefficient == pytest.approx(1.0)
    m2f, m2r, m2c = p.sprung_mass_split()
    assert m2c == pytest.approx(0.0, abs=1e-9)
    assert m2f + m2r == pytest.approx(p.m2)
    assert m2f * p.a == pytest.approx(m2r * p.b)
    quarter = []
    for m2i, m1, ks, kt in ((m2f, p.m1f, p.ksf, p.ktf), (m2r, p.m1r, p.ksr, p.ktr)):
        q = quarter_car(QuarterCarParams(ks=ks, kt=kt, m2=m2i, m1=m1), cs=0.0)
        quarter.extend(np.sort(np.abs(np.linalg.eigvals(q.A)))[::2] / (2 * math.pi))
    np.testing.assert_allclose(half_car(p).natural_frequencies(), np.sort(quarter), rtol=1e-9)


def test_sprung_mass_split_eq_4_1_holds_in_general():
    p = HalfCarParams()
    m2f, m2r, m2c = p.sprung_mass_split()
    assert m2f + m2r + m2c == pytest.approx(p.m2)
    assert m2f * p.a - m2r * p.b == pytest.approx(0.0, abs=1e-9)
    assert m2f * p.a**2 + m2r * p.b**2 == pytest.approx(p.i_pitch)


def _fresp(sys, omegas):
    """G(jw) = C (jw I - A)^-1 B + D, shape (n_freq, outputs, inputs)."""
    n = sys.A.shape[0]
    return np.array([sys.C @ np.linalg.solve(1j * w * np.eye(n) - sys.A, sys.B) + sys.D for w in omegas])


def test_full_car_in_symmetric_motion_is_the_half_car():
    """Same road under left and right wheels: bounce/pitch response equals the half car's."""
    p = FullCarParams()
    full = full_car(p).statespace()
    half = half_car(p.half_car()).statespace()
    omegas = np.array([0.5, 2 * np.pi * 1.4, 2 * np.pi * 9.8, 200.0])
    gfull, ghalf = _fresp(full, omegas), _fresp(half, omegas)
    fi, hi = full.input_index, half.input_index
    for road_f, road_r in ((1.0, 0.0), (0.0, 1.0)):
        for out_full, out_half in (("body_accel", "body_accel"), ("pitch_accel", "pitch_accel"), ("deflection_A", "deflection_F")):
            of, oh = full.output_index[out_full], half.output_index[out_half]
            gf = sum(w * gfull[:, of, fi[f"x0_{c}"]] for c, w in (("A", road_f), ("B", road_f), ("C", road_r), ("D", road_r)))
            gh = sum(w * ghalf[:, oh, hi[f"x0_{c}"]] for c, w in (("F", road_f), ("R", road_r)))
            np.testing.assert_allclose(gf, gh, rtol=1e-9, atol=1e-12)
    # left and right roads of equal size excite opposite roll: a symmetric road gives none
    roll = gfull[:, full.output_index["roll_accel"]]
    np.testing.assert_allclose(roll[:, fi["x0_A"]], -roll[:, fi["x0_B"]], rtol=1e-9)
    assert np.abs(roll[:, fi["x0_A"]]).max() > 1.0


def test_outputs_are_consistent_with_states():
    m = full_car()
    rng = np.random.default_rng(0)
    x, f, w = rng.normal(size=14), rng.normal(size=4) * 100, rng.normal(size=4) * 0.01
    y = m.C @ x + m.D1 @ f + m.D2 @ w
    xdot = m.A @ x + m.B @ f + m.E @ w
    s = m.states.index
    assert y[0] == pytest.approx(xdot[s("x2_dot")])
    assert y[1] == pytest.approx(xdot[s("phi_dot")])
    assert y[2] == pytest.approx(xdot[s("theta_dot")])
    # deflection at B (FR): x2 - a theta - t phi - x1B; tyre deflection x1B - x0B
    p = FullCarParams()
    assert y[4] == pytest.approx(x[s("x2")] - p.a * x[s("theta")] - p.t * x[s("phi")] - x[s("x1_B")])
    assert y[8] == pytest.approx(x[s("x1_B")] - w[1])


def test_statespace_names_and_shapes():
    sys = full_car().statespace()
    assert isinstance(sys, control.StateSpace)
    assert (sys.nstates, sys.ninputs, sys.noutputs) == (14, 8, 11)
    assert sys.input_labels == ["f_A", "f_B", "f_C", "f_D", "x0_A", "x0_B", "x0_C", "x0_D"]
    assert sys.state_labels == list(FULL_CAR_STATES)
    h = half_car().statespace()
    assert (h.nstates, h.ninputs, h.noutputs) == (8, 4, 6)
    assert h.output_labels[:2] == ["body_accel", "pitch_accel"]
    assert np.all(np.linalg.eigvals(sys.A).real < 0)  # passive car is stable


@pytest.mark.parametrize("cls,field", [(HalfCarParams, "m2"), (HalfCarParams, "a"), (FullCarParams, "t"), (FullCarParams, "kt")])
def test_bad_parameters_raise(cls, field):
    with pytest.raises(ValueError):
        cls(**{field: 0.0})
    with pytest.raises(ValueError):
        cls(**{field: float("nan")})


@pytest.mark.parametrize("cls,field", [(HalfCarParams, "csf"), (FullCarParams, "cs_rear")])
def test_negative_damping_raises(cls, field):
    with pytest.raises(ValueError):
        cls(**{field: -1.0})
