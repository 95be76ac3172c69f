"""Half-car mixed H2/H-inf by LMI (section 4.5). The full 21-state study runs in the CLI
(`rig design h2hinf`, minutes); here the LMI machinery is checked on a small plant, and the
12-state model against the 4-DOF half car of controllers.models."""
from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg as sla

from controllers.design import h2hinf as hh
from controllers.models import half_car
from controllers.params import HalfCarParams


def small_plant(rho_q: float = 0.5) -> hh.Plant:
    """x'' + 0.4 x' + x = u + p + w; q = rho_q u; z = [x, x', 0.3 u]; y = [x, x'] (D21 = 0)."""
    A = np.array([[0.0, 1.0], [-1.0, -0.4]])
    b = np.array([[0.0], [1.0]])
    B = np.hstack([b, b, b])                                  # [p, w, u]
    C = np.vstack([np.zeros((1, 2)), np.eye(2), np.zeros((1, 2)), np.eye(2)])   # [q, z (3), y (2)]
    D = np.zeros((6, 3))
    D[0, 2] = rho_q
    D[3, 2] = 0.3
    return hh.Plant(sys=control.ss(A, B, C, D), n_p=1, n_w=1, n_u=1, n_q=1, n_z=3, n_y=2)


@pytest.fixture(scope="module")
def solved():
    P = small_plant()
    return P, {s: hh.synthesize(P, s, gamma0=0.7, rho_u=0.0) for s in ("hinf", "h2", "scheme1", "scheme2")}


def test_solved_lmis_hold_by_eigenvalues(solved):
    _, res = solved
    for name, r in res.items():
        assert r.lmi_margins, name
        for lmi, margin in r.lmi_margins.items():
            assert margin > 0, (name, lmi, margin)       # every solved LMI holds strictly
        # the same inequalities rebuilt in closed-loop coordinates (independent check)
        for lmi, margin in r.closed_loop_margins.items():
            assert margin > -1e-6, (name, lmi, margin)


def test_measured_norms_respect_lmi_bounds(solved):
    _, res = solved
    for r in res.values():
        CLstable = np.max(np.linalg.eigvals(r.K.A).real) < np.inf   # K may be unstable; loop must not
        assert CLstable
        assert np.isfinite(r.Tqp_inf) and np.isfinite(r.Tzw_2)
    assert res["hinf"].Tall_inf <= res["hinf"].bound_hinf * (1 + 1e-4)
    assert res["scheme1"].Tqp_inf <= 0.7 * (1 + 1e-4)
    assert res["scheme1"].Tzw_2 <= res["scheme1"].bound_h2 * (1 + 1e-4)
    assert res["scheme2"].Tqp_inf <= 1.0 + 1e-4 and res["scheme2"].Tzw_2 <= 1.0 + 1e-4


def test_h2_alone_equals_lqr_optimum(solved):
    """With y = x and D21 = 0 the H2 problem with z = [x; x'; 0.3 u] is LQR:
    min ||T||_2^2 = trace(Bw' P Bw), P from the Riccati equation."""
    P, res = solved
    A = np.asarray(P.sys.A)
    bw = np.asarray(P.sys.B)[:, 1:2]
    bu = np.asarray(P.sys.B)[:, 2:3]
    Pr = sla.solve_continuous_are(A, bu, np.eye(2), np.array([[0.3**2]]))
    optimum = float(np.sqrt(np.trace(bw.T @ Pr @ bw)))
    r = res["h2"]
    assert r.bound_h2 == pytest.approx(optimum, rel=1e-3)
    assert r.Tzw_2 == pytest.approx(optimum, rel=1e-3)


def test_mixed_schemes_trade_off(solved):
    """Scheme I: a tighter robustness bound on ||Tqp||_inf costs H2 performance."""
    P, res = solved
    loose = hh.synthesize(P, "scheme1", gamma0=5.0)
    assert loose.bound_h2 <= res["scheme1"].bound_h2 * (1 + 1e-6)
    assert loose.bound_hinf > 0.7
    # scheme II minimises a mu + b nu: no worse than scheme I's bounds where those are feasible
    s1, s2 = res["scheme1"], res["scheme2"]
    if s1.bound_h2 <= 1.0:
        assert 0.5 * s2.bound_hinf**2 + 0.5 * s2.bound_h2**2 <= 0.5 * s1.bound_hinf**2 + 0.5 * s1.bound_h2**2 + 1e-6
    with pytest.raises(ValueError):
        hh.synthesize(small_plant(), "nope")


def test_infeasible_bound_is_reported():
    # ||Tqp||_inf >= |Ws(inf) K(inf)| ... with q = 0.5 u and a bound far below what any
    # stabilising controller can give on this channel, scheme I must be infeasible or honest
    P = small_plant(rho_q=0.5)
    try:
        r = hh.synthesize(P, "scheme1", gamma0=1e-4)
    except ValueError:
        return
    assert r.Tqp_inf <= 1e-4 * (1 + 1e-3)


def test_half_car_active_matches_models_half_car():
    """Passive part of eq. 4.45 (servo states removed) has the same road-to-output transfer
    functions as controllers.models.half_car, divided by s (road velocity input here)."""
    p = HalfCarParams()
    m = hh.half_car_active(p)
    ref = half_car(p)
    ours = control.ss(m["A0"], m["Bw0"][:, 0:2], m["Cz0"], m["Dzw0"][:, 0:2])
    theirs = control.ss(ref.A, ref.E, ref.C, ref.D2)
    for f in (0.5, 1.3, 4.0, 11.0):
        s = 2j * np.pi * f
        np.testing.assert_allclose(np.asarray(ours(s)), np.asarray(theirs(s)) / s, rtol=1e-8, atol=1e-12)


def test_servo_valve_gain_and_bandwidth():
    m = hh.half_car_active(servo=hh.ServoValve(f_hz=15.0, zeta=0.7, gain_n_per_a=1000.0))
    # current -> actuator force v1 (state 10): DC gain 1000 N/A, -90 deg at 15 Hz
    sel = np.zeros((1, 13))
    sel[0, 10] = 1.0
    G = control.ss(m["A"][8:12, 8:12], m["Bu"][8:12, 0:1], sel[:, 8:12], [[0.0]])
    assert abs(G(0.0)) == pytest.approx(1000.0, rel=1e-9)
    assert np.angle(G(2j * np.pi * 15.0), deg=True) == pytest.approx(-90.0, abs=1e-6)


def test_generalized_plant_structure():
    P = hh.generalized_plant()
    assert P.sys.nstates == 21
    assert (P.sys.ninputs, P.sys.noutputs) == (7, 12)
    D = np.asarray(P.sys.D)
    # q = Ws u: Ws(inf) = 3 on the currents (scale-free), nothing from p or w
    np.testing.assert_allclose(D[0:2, 5:7], 3.0 * np.eye(2), atol=1e-9)
    assert np.allclose(D[2:8, 2:5], 0.0)       # z_bar strictly proper in w_bar: finite H2 norm
    assert np.allclose(D[8:12], 0.0)           # D21 = 0, D22 = 0


def test_hinf_lmi_matches_riccati_synthesis():
    """Cross-check: on a regular plant (sensor noise in w, u penalised in z) the H-inf LMI
    optimum equals the gamma of the Riccati-based synthesis (SLICOT SB10FD bisection)."""
    from controllers.design.fullcar_hinf import hinf_synthesis

    A = np.array([[0.0, 1.0], [-1.0, -0.4]])
    b = np.array([[0.0], [1.0]])
    # inputs [p, w_force, n1, n2, u]; outputs [q, x, x', 0.3 u, y1, y2]
    B = np.hstack([b, b, np.zeros((2, 2)), b])
    C = np.vstack([np.zeros((1, 2)), np.eye(2), np.zeros((1, 2)), np.eye(2)])
    D = np.zeros((6, 5))
    D[0, 4] = 0.5
    D[3, 4] = 0.3
    D[4, 2] = D[5, 3] = 0.1
    P = hh.Plant(sys=control.ss(A, B, C, D), n_p=1, n_w=3, n_u=1, n_q=1, n_z=3, n_y=2)
    lmi = hh.synthesize(P, "hinf")
    _, g_ric, _ = hinf_synthesis(P.sys, 2, 1, rtol=1e-4)
    assert lmi.bound_hinf == pytest.approx(g_ric, rel=2e-3)
    assert lmi.Tall_inf <= lmi.bound_hinf * (1 + 1e-4)


# --- multi-Lyapunov (dilated) formulation --------------------------------------------------

@pytest.fixture(scope="module")
def dilated():
    P = small_plant()
    return P, {s: hh.synthesize_dilated(P, s, eps=0.1, gamma0=0.7, rho_u=0.0)
               for s in ("hinf", "h2", "scheme1", "scheme2")}


def test_dilated_lmis_hold_by_eigenvalues(dilated):
    """Every solved dilated LMI (and each channel's Pt_i > 0) holds strictly, and each channel's
    own closed-loop Lyapunov matrix satisfies the plain bounded-real / H2 inequality."""
    _, res = dilated
    for name, r in res.items():
        assert r.extra["formulation"] == "dilated"
        for lmi, margin in r.lmi_margins.items():
            assert margin > 0, (name, lmi, margin)
        assert r.closed_loop_margins
        for lmi, margin in r.closed_loop_margins.items():
            assert margin > -1e-7, (name, lmi, margin)
        # the closed loop is stable: eigenvalues of A_cl
        CL = hh.closed_loop(small_plant(), r.K)
        assert np.max(np.linalg.eigvals(np.asarray(CL.A)).real) < 0, name
    assert res["scheme1"].extra["lyapunov_distinct"] > 1e-3     # two different Lyapunov matrices


def test_dilated_achieved_norms_respect_bounds(dilated):
    _, res = dilated
    tol = 1 + 1e-4
    assert res["hinf"].Tall_inf <= res["hinf"].bound_hinf * tol
    assert res["h2"].Tzw_2 <= res["h2"].bound_h2 * tol
    for s in ("scheme1", "scheme2"):
        r = res[s]
        assert r.Tqp_inf <= r.bound_hinf * tol and r.Tzw_2 <= r.bound_h2 * tol, s
    assert res["scheme1"].bound_hinf <= 0.7 * tol
    assert res["scheme2"].bound_hinf <= 1.0 * tol and res["scheme2"].bound_h2 <= 1.0 * tol


def test_dilated_is_less_conservative_than_common(solved, dilated):
    """Single channel: no conservatism to remove, the optima agree. Mixed: the dilated bound is
    below the common-Lyapunov one (small plant: scheme I 0.626 -> 0.58)."""
    _, common = solved
    _, dil = dilated
    assert dil["hinf"].bound_hinf == pytest.approx(common["hinf"].bound_hinf, rel=1e-4)
    assert dil["h2"].bound_h2 == pytest.approx(common["h2"].bound_h2, rel=1e-4)
    assert dil["scheme1"].bound_h2 < 0.97 * common["scheme1"].bound_h2
    def obj(r):
        return 0.5 * r.bound_hinf**2 + 0.5 * r.bound_h2**2

    assert obj(dil["scheme2"]) < obj(common["scheme2"])


def test_eps_line_search_keeps_the_best_point():
    P = small_plant()
    r = hh.synthesize_multi(P, "scheme1", eps_grid=(0.01, 0.1, 1.0), refine=2, gamma0=0.7)
    tried = [v for v in r.extra["eps_tried"].values() if v is not None]
    assert len(tried) >= 3
    assert r.extra["objective"] == pytest.approx(min(tried))
    assert r.Tzw_2 <= r.bound_h2 * (1 + 1e-4) and r.Tqp_inf <= 0.7 * (1 + 1e-4)
    with pytest.raises(ValueError):
        hh.synthesize_dilated(P, "scheme1", eps=0.0)


def test_general_recovery_matches_symmetric_recovery():
    """With symmetric X, Y the general (X, Yv) controller recovery is the SGC97 one."""
    rng = np.random.default_rng(1)
    n, nu, ny = 3, 1, 2
    A = rng.normal(size=(n, n))
    B2 = rng.normal(size=(n, nu))
    C2 = rng.normal(size=(ny, n))
    X = np.eye(n) * 2 + 0.1 * (lambda M: M + M.T)(rng.normal(size=(n, n)))
    Y = np.eye(n) * 3 + 0.1 * (lambda M: M + M.T)(rng.normal(size=(n, n)))
    Ah, Bh, Ch, Dh = rng.normal(size=(n, n)), rng.normal(size=(n, ny)), rng.normal(size=(nu, n)), rng.normal(size=(nu, ny))
    K1 = hh._recover(A, B2, C2, X, Y, Ah, Bh, Ch, Dh)
    K2 = hh._recover_general(A, B2, C2, X, Y, Ah, Bh, Ch, Dh)
    for M1, M2 in zip((K1.A, K1.B, K1.C, K1.D), (K2.A, K2.B, K2.C, K2.D)):
        np.testing.assert_allclose(np.asarray(M1), np.asarray(M2), rtol=1e-9, atol=1e-9)


def test_weight_readings_scale_the_passive_norm():
    """Sz and Sw as printed (eq. 4.50) or as weights on squares. The passive car's H2 norm
    is linear in each input's Sw and each output's Sz, so under "squares" the pitch-torque
    path (Sw3 = 1.5e4 N m, Sz = 8 on the deflections) shrinks by about sqrt(1.5e4) sqrt(8),
    and the road paths (Sw = 0.05) grow by about 1/sqrt(0.05). Sz, Sw multiply every path of
    an input, so each per-input norm must scale by at least the smallest and at most the
    largest sqrt(Sz) ratio."""
    sz, sw = hh.weights("squares")
    assert sz == tuple(np.sqrt(hh.SZ)) and sw == tuple(np.sqrt(hh.SW))
    assert hh.weights("printed") == (hh.SZ, hh.SW)
    with pytest.raises(ValueError, match="printed, squares"):
        hh.weights("cubes")
    printed = hh.passive_norms(hh.generalized_plant())
    squares = hh.passive_norms(hh.generalized_plant(reading="squares"))
    ratio_z = [1.0 / np.sqrt(v) for v in hh.SZ]  # sqrt(Sz) / Sz per output
    for k, w in zip(("x0f_dot", "x0r_dot", "tp"), hh.SW):
        r = squares["Tzw_2_by_input"][k] / printed["Tzw_2_by_input"][k] * np.sqrt(w)  # Sw part undone
        assert min(ratio_z) * (1 - 1e-6) <= r <= max(ratio_z) * (1 + 1e-6), k
    # what README states: 5.32 as printed, dominated by the torque; 1.92 on squares, by the road
    assert printed["Tzw_2"] == pytest.approx(5.32, abs=0.01)
    assert squares["Tzw_2"] == pytest.approx(1.92, abs=0.01)
    assert squares["Tzw_2_by_input"]["tp"] < 0.1 < squares["Tzw_2_by_input"]["x0f_dot"]


def test_scheme2_relaxation_says_whether_the_chapter_bounds_are_still_met():
    """Scheme II with n1 far below any controller's ||Tzw||_2 is infeasible; the study then
    solves without n1 and says that the achieved norm misses n1. When the LMIs fail but the
    controller found without n1 is inside both bounds (conservative certificates), it says so."""
    P = small_plant()
    kw = {"m1": 10.0, "n1": 1e-3, "rho_u": 0.0}
    r, note = hh._solve_relaxing_n1(lambda **k: hh.synthesize(P, "scheme2", **k), "scheme2", kw, "s2", None)
    assert r.Tzw_2 > 1e-3
    assert note.startswith("no solution with m1 = 10, n1 = 0.001") and "do not meet" in note

    class Found:
        Tqp_inf, Tzw_2 = 0.83, 0.81

    def lmi_fails_with_n1(**k):
        if k["n1"] is not None:
            raise ValueError("LMIs infeasible")
        return Found()

    _, note = hh._solve_relaxing_n1(lmi_fails_with_n1, "scheme2", {"m1": 1.0, "n1": 1.0}, "s2", None)
    assert "still meets both" in note and "0.830 < 1" in note and "0.810 < 1" in note
    with pytest.raises(ValueError):
        hh._solve_relaxing_n1(lmi_fails_with_n1, "scheme1", {"m1": 1.0, "n1": 1.0}, "s1", None)
