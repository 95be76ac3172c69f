"""controllers.twr on a known linear system: the H1 FRF matches the analytic response, the
regularised inverse handles a rank-deficient matrix, and iteration drives the error down."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from controllers import twr

RATE = 200.0


def resonator(f0, zeta, gain=1.0, delay=0):
    """A discrete 2nd-order band-pass (bilinear) with a pure delay of ``delay`` samples."""
    w0 = 2 * np.pi * f0
    b, a = signal.bilinear([gain * 2 * zeta * w0, 0.0], [1.0, 2 * zeta * w0, w0**2], RATE)
    return np.concatenate([np.zeros(delay), b]), a


SYS = [[resonator(1.2, 0.25, 1.0, 2), resonator(8.0, 0.1, 0.3, 1)],
       [resonator(10.0, 0.15, 0.5, 3), resonator(3.0, 0.2, 1.5, 2)],
       ]


def simulate(u, sys=SYS, noise=0.0, rng=None):
    p = len(sys)
    y = np.zeros((u.shape[0], p))
    for i in range(p):
        for j in range(u.shape[1]):
            b, a = sys[i][j]
            y[:, i] += signal.lfilter(b, a, u[:, j])
    if noise:
        y += noise * rng.standard_normal(y.shape)
    return y


def analytic(f, sys=SYS):
    H = np.zeros((f.size, len(sys), len(sys[0])), complex)
    for i, row in enumerate(sys):
        for j, (b, a) in enumerate(row):
            H[:, i, j] = signal.freqz(b, a, worN=f, fs=RATE)[1]
    return H


def test_h1_matches_the_analytic_frf_and_coherence_is_high():
    rng = np.random.default_rng(0)
    u = rng.standard_normal((int(120 * RATE), 2))
    y = simulate(u, noise=0.01, rng=rng)
    frf = twr.estimate_frf(u, y, RATE, resolution_hz=0.125)
    assert frf.f[1] <= 0.125
    band = frf.in_band(0.5, 25.0)
    Ha = analytic(frf.f[band])
    err = np.abs(frf.H[band] - Ha) / np.abs(Ha).max(axis=0, keepdims=True)
    assert np.median(err) < 0.02 and np.percentile(err, 95) < 0.05
    # the 1.2 Hz mode is resolved: the peak of |H11| sits within one bin of 1.2 Hz
    k = np.argmax(np.abs(frf.H[band, 0, 0]))
    assert abs(frf.f[band][k] - 1.2) <= frf.f[1]
    assert np.median(frf.multiple_coherence[band]) > 0.95
    coh = frf.coherence
    assert np.all((coh >= 0) & (coh <= 1 + 1e-9))
    # the multiple coherence of an output is at least its best ordinary coherence
    assert np.all(frf.multiple_coherence[band] >= coh[band].max(axis=2) - 1e-9)
    # each output's ordinary coherence is highest with the input that drives it hardest
    assert np.median(coh[band, 0, 0]) > np.median(coh[band, 0, 1])


def test_merging_more_data_equals_one_estimate_of_all():
    rng = np.random.default_rng(1)
    u = rng.standard_normal((int(60 * RATE), 2))
    y = simulate(u)
    half = u.shape[0] // 2
    a = twr.estimate_frf(u[:half], y[:half], RATE, 0.25).merged(u[half:], y[half:])
    b = twr.estimate_frf(u[:half], y[:half], RATE, 0.25)
    assert a.averages > b.averages
    band = a.in_band(1, 20)
    Ha = analytic(a.f[band])
    assert np.abs(a.H[band] - Ha).mean() < np.abs(b.H[band] - Ha).mean()


@pytest.mark.parametrize("method", twr.METHODS)
def test_inverse_of_a_rank_deficient_matrix(method):
    # 3 outputs from 2 inputs padded to a square 3x3: rank 2 (as body accel on 4 corners is rank 3)
    f = np.linspace(0, 50, 101)
    rng = np.random.default_rng(2)
    A = rng.standard_normal((3, 2)) + 1j * rng.standard_normal((3, 2))
    H = np.repeat(np.hstack([A, A @ np.array([[1.0], [1.0]])])[None], f.size, axis=0)  # 3x3, rank 2
    inv = twr.regularised_inverse((f, H), band=(1.0, 30.0), method=method, threshold=0.02)
    inside = (f >= 1) & (f <= 30)
    assert np.all(inv.rank[inside] == 2)
    assert np.all(inv.Hinv[f > 36] == 0) and np.all(inv.Hinv[f < 0.8] == 0)
    assert np.isfinite(inv.Hinv).all()
    # on the range of H the inverse reproduces: H Hinv y = y for y = H u
    y = H[0] @ (rng.standard_normal(3) + 0j)
    k = np.flatnonzero(inside)[0]
    np.testing.assert_allclose(H[k] @ (inv.Hinv[k] @ y), y, rtol=1e-2 if method == "tikhonov" else 1e-9)


def test_iteration_converges_on_the_linear_system():
    rng = np.random.default_rng(3)
    ident = rng.standard_normal((int(60 * RATE), 2))
    frf = twr.estimate_frf(ident, simulate(ident, noise=0.02, rng=rng), RATE, 0.25)
    inv = twr.regularised_inverse(frf, band=(0.5, 25.0), method="tsvd", threshold=0.05)
    # a target the system can make: the response to a band-limited "road"
    road = twr.band_pass(rng.standard_normal((int(30 * RATE), 2)), RATE, 0.5, 20.0) * twr.end_taper(
        int(30 * RATE), RATE, 1.0)[:, None]
    target = simulate(road)
    drive = twr.initial_drive(target, inv, RATE)
    errors = []
    for _ in range(6):
        y = simulate(drive)
        errors.append(twr.rms_error_pct(target, y, RATE, (0.5, 20.0)))
        drive = twr.correct(drive, target - y, inv, RATE, gain=0.9)
    errors = np.array(errors)
    assert np.all(errors[-1] < errors[0]) and np.all(errors[-1] < 2.0)
    # the drive comes back to the road where H is well conditioned (above ~15 Hz its smaller
    # singular value falls below the TSVD threshold and that part of the drive is left out)
    rel = np.sqrt(np.mean(twr.band_pass(drive - road, RATE, 2, 12) ** 2, axis=0)) / np.sqrt(
        np.mean(twr.band_pass(road, RATE, 2, 12) ** 2, axis=0))
    assert np.all(rel < 0.05)


def test_rms_error_and_band_pass():
    t = np.arange(4000) / RATE
    x = np.sin(2 * np.pi * 5 * t) + np.sin(2 * np.pi * 40 * t)
    bp = twr.band_pass(x, RATE, 1, 20)
    assert np.abs(bp[500:-500] - np.sin(2 * np.pi * 5 * t[500:-500])).max() < 0.02
    e = twr.rms_error_pct(x[:, None], 1.1 * x[:, None], RATE, (1, 20))
    assert abs(e[0] - 10.0) < 0.2


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="gain"):
        twr.correct(np.zeros((10, 1)), np.zeros((10, 1)), None, RATE, gain=1.5)
    with pytest.raises(ValueError, match="method"):
        twr.regularised_inverse((np.arange(3.0), np.ones((3, 1, 1))), (1, 2), method="lu")
    with pytest.raises(ValueError, match="segment"):
        twr.estimate_frf(np.zeros((300, 4)), np.zeros((300, 4)), RATE, 0.125)
