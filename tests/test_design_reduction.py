"""Order reduction (section 4.6.3): error bounds of BT and Glover's OHNR, modal truncation."""
from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.design import reduction as red


def random_stable(n: int, m: int, p: int, seed: int) -> control.StateSpace:
    """A stable MIMO system with distinct, well-spread poles (real and complex pairs)."""
    rng = np.random.default_rng(seed)
    blocks = []
    while sum(b.shape[0] for b in blocks) < n:
        if n - sum(b.shape[0] for b in blocks) >= 2 and rng.random() < 0.6:
            sig, om = -rng.uniform(0.1, 5.0), rng.uniform(0.5, 20.0)
            blocks.append(np.array([[sig, om], [-om, sig]]))
        else:
            blocks.append(np.array([[-rng.uniform(0.1, 30.0)]]))
    A0 = np.zeros((n, n))
    i = 0
    for b in blocks:
        A0[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    T = Q * rng.uniform(0.5, 2.0, n)             # well-conditioned similarity
    A = T @ A0 @ np.linalg.inv(T)
    return control.ss(A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m)))


SYSTEMS = [random_stable(14, 3, 2, s) for s in range(3)]


@pytest.mark.parametrize("G", SYSTEMS)
def test_hsv_match_python_control(G):
    ours = red.hankel_singular_values(G)
    np.testing.assert_allclose(ours, np.sort(control.hsvd(G))[::-1], rtol=1e-6, atol=1e-9 * ours[0])


@pytest.mark.parametrize("G", SYSTEMS)
@pytest.mark.parametrize("k", [3, 6, 9])
def test_balanced_truncation_bound(G, k):
    Gk = red.balanced_truncation(G, k)
    assert Gk.nstates == k
    assert np.all(Gk.poles().real < 0)
    sigma = red.hankel_singular_values(G)
    err = red.hinf_norm(G - Gk)
    assert err <= red.bt_error_bound(G, k) * (1 + 1e-6)
    assert err >= sigma[k] * (1 - 1e-6)          # no order-k model beats sigma_{k+1}


@pytest.mark.parametrize("G", SYSTEMS)
@pytest.mark.parametrize("k", [2, 5, 8, 11])
def test_ohnr_hankel_error_equals_next_sigma(G, k):
    Gk = red.hankel_norm_approximation(G, k)
    assert Gk.nstates == k
    assert np.all(Gk.poles().real < 0)
    sigma = red.hankel_singular_values(G)
    assert red.hankel_norm(G - Gk) == pytest.approx(sigma[k], rel=1e-6)
    hank, hinf_bound = red.ohnr_error_bounds(G, k)
    assert hank == pytest.approx(sigma[k])
    assert red.hinf_norm(G - Gk) <= hinf_bound * (1 + 1e-6)


def test_ohnr_beats_bt_in_hankel_norm():
    G = SYSTEMS[0]
    for k in (4, 7):
        e_ohnr = red.hankel_norm(G - red.hankel_norm_approximation(G, k))
        e_bt = red.hankel_norm(G - red.balanced_truncation(G, k))
        assert e_ohnr <= e_bt * (1 + 1e-9)


def test_ohnr_square_full_tail_is_allpass_error():
    """With k + r = n the error G - G_k is sigma_{k+1} times an all-pass: flat gain."""
    G = random_stable(6, 2, 2, 7)
    k = 5
    Gk = red.hankel_norm_approximation(G, k)
    sigma = red.hankel_singular_values(G)
    w = np.logspace(-2, 3, 60)
    resp = (G - Gk)(1j * w)
    gains = [np.linalg.svd(resp[:, :, i], compute_uv=False) for i in range(w.size)]
    np.testing.assert_allclose(np.array(gains), sigma[k], rtol=1e-5)


def test_modal_truncation_keeps_slowest_poles():
    G = SYSTEMS[1]
    poles = G.poles()
    for k in (4, 8):
        Gk = red.modal_truncation(G, k)
        kept = Gk.poles()
        assert Gk.nstates == k
        # every kept pole is a pole of G, and every pole slower than the slowest dropped one
        # is kept (a faster real mode may fill the last slot when a pair does not fit)
        assert all(np.min(np.abs(poles - q)) < 1e-6 for q in kept)
        dropped = [q for q in poles if np.min(np.abs(kept - q)) > 1e-6]
        slowest_dropped = min(abs(q) for q in dropped)
        for q in poles:
            if abs(q) < slowest_dropped - 1e-9:
                assert np.min(np.abs(kept - q)) < 1e-6
        # modal truncation keeps D: the error vanishes at infinite frequency
        np.testing.assert_allclose(Gk.D, G.D)


def test_unstable_part_is_kept():
    Gs = random_stable(8, 1, 1, 3)
    Gu = control.ss([[0.5]], [[1.0]], [[2.0]], [[0.0]])
    G = control.parallel(Gs, Gu)
    for method in red.METHODS:
        Gk = red.reduce(G, 4, method)
        p = Gk.poles()
        assert np.sum(p.real > 0) == 1
        assert np.min(np.abs(p - 0.5)) < 1e-8
    with pytest.raises(ValueError):
        red.reduce(G, 0, "bt")


def test_bad_method_and_discrete_rejected():
    with pytest.raises(ValueError):
        red.reduce(SYSTEMS[0], 3, "nope")
    with pytest.raises(ValueError):
        red.reduce(control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), 1, "bt")
