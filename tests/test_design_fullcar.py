"""Full-car H-inf output feedback (section 4.6.2) and its order reduction (4.6.3)."""
from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.design import fullcar_hinf as fh
from controllers.design import reduction as red


@pytest.fixture(scope="module")
def design():
    return fh.design_fullcar_hinf()


def test_generalized_plant_shape_and_order():
    P = fh.generalized_plant()
    assert P.nstates == 20                       # 14 car states + 3 second-order weights
    assert (P.ninputs, P.noutputs) == (4 + 3 + 4, 11 + 3)
    D12 = P.D[:11, 7:]
    D21 = P.D[11:, :7]
    assert np.linalg.matrix_rank(D12) == 4       # forces are penalised
    assert np.linalg.matrix_rank(D21) == 3       # sensor noise makes D21 full row rank
    # W1 at high frequency -> 1, at the 4-12.5 Hz band it raises the weight above 1
    W1 = control.tf(list(fh.W1_NUM), list(fh.W1_DEN))
    assert abs(W1(2j * np.pi * 5.0)) > 3.0 and abs(W1(1e5j)) == pytest.approx(1.0, rel=1e-3)


def test_hinf_controller_achieves_its_gamma(design):
    K = design.K
    assert K.nstates == 20
    CL = fh.closed_loop(design.P, K)
    assert np.max(CL.poles().real) < 0
    assert red.hinf_norm(CL) <= design.gamma * (1 + 1e-6)
    # optimality to the bisection tolerance: 1 % less is not achieved
    assert fh._try_gamma(design.P, 0.99 * design.gamma, 3, 4) is None


def test_bisection_matches_hinfsyn_on_a_well_conditioned_plant():
    """On a small plant where SB10AD is reliable, both give the same optimal gamma."""
    G = control.ss(control.tf([1.0], [1.0, 0.4, 1.0]))
    A, B, C = G.A, G.B, G.C
    n = A.shape[0]
    # z = [y; 0.1 u], y_meas = y + 0.1 n ; w = [d (input disturbance), n]
    Bp = np.hstack([B, np.zeros((n, 1)), B])
    Cp = np.vstack([C, np.zeros((1, n)), C])
    Dp = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.1, 0.0]])
    P = control.ss(A, Bp, Cp, Dp)
    _, _, g_slicot, _ = control.hinfsyn(P, 1, 1)
    _, g_ours, _ = fh.hinf_synthesis(P, 1, 1)
    assert g_ours == pytest.approx(g_slicot, rel=5e-3)


def test_reduction_table_obeys_error_bounds(design):
    t = fh.reduction_tables(design, orders=[10, 8, 6])
    sigma = red.hankel_singular_values(design.K)
    for k in (10, 8, 6):
        assert t["rows"]["ohnr"][k]["lambda"] == pytest.approx(sigma[k], rel=1e-5)
        assert t["rows"]["bt"][k]["beta"] <= 2 * sigma[k:].sum() * (1 + 1e-6)
        assert t["rows"]["ohnr"][k]["lambda"] <= t["rows"]["bt"][k]["lambda"] * (1 + 1e-9)
        assert t["rows"]["ohnr"][k]["order"] == k
    # the chapter's conclusion at order 8: OHNR has the smallest errors, MT the largest
    r8 = {m: t["rows"][m][8] for m in ("ohnr", "bt", "mt")}
    assert r8["ohnr"]["beta"] < r8["bt"]["beta"] < r8["mt"]["beta"]
    assert np.isfinite(r8["ohnr"]["gamma"])      # the 8th-order OHNR loop is stable


def test_active_loop_lowers_body_resonance(design):
    """|x2''/x0A| near the body mode (1-2 Hz, cf. Figures 4.40/4.45): the H-inf loop is
    clearly below the passive car; the road-to-acceleration gain at 0.1 Hz is unchanged."""
    f = np.linspace(1.0, 2.0, 60)
    active = fh.frequency_response(design, design.K, f)
    passive = fh.frequency_response(design, None, f)
    assert active.max() < 0.75 * passive.max()
    lo = np.array([0.1])
    assert fh.frequency_response(design, design.K, lo)[0] == pytest.approx(
        fh.frequency_response(design, None, lo)[0], rel=0.05)
