"""Road inputs (section 4.2): Table 4.1 RMS, PSD conversions, generators against their targets."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from controllers import road

TOL = road.FIT_TOLERANCE_DB  # mean |err| <= 0.5 dB, max |err| <= 1.5 dB over 1/3-octave bands


@pytest.mark.parametrize("name", list(road.GRADES))
def test_table_4_1_rms_matches_closed_form_within_0p1_percent(name):
    g = road.GRADES[name]
    # Stated tolerance 0.1 %: A's 3.81 mm is 3.806 rounded (0.094 %), and F's 121.80 mm is
    # 2 x E's rounded 60.90 (the closed form gives 121.806, so 121.81 would be right).
    assert road.sigma_band(g.gq_n0_m3) == pytest.approx(g.sigma_table_m, rel=1e-3)


def test_grades_are_factor_four_apart_and_bounds_bracket_the_mean():
    names = list(road.GRADES)
    for a, b in itertools.pairwise(names):
        assert road.GRADES[b].gq_n0_m3 == pytest.approx(4 * road.GRADES[a].gq_n0_m3)
    for g in road.GRADES.values():
        assert g.lower_m3 < g.gq_n0_m3 < g.upper_m3
        assert math.sqrt(g.lower_m3 * g.upper_m3) == pytest.approx(g.gq_n0_m3)
    assert road.grade("c") is road.GRADES["C"]
    with pytest.raises(ValueError, match="unknown road grade"):
        road.grade("I")


def test_sigma_band_equals_numeric_integral_of_eq_4_4():
    n = np.geomspace(road.N_MIN, road.N_MAX, 200001)
    var = np.trapezoid(road.gq_spatial(n, 64e-6), n)
    assert road.sigma_band(64e-6) == pytest.approx(math.sqrt(var), rel=1e-6)
    # another exponent, numerically
    var15 = np.trapezoid(road.gq_spatial(n, 64e-6, w=1.5), n)
    assert road.sigma_band(64e-6, w=1.5) == pytest.approx(math.sqrt(var15), rel=1e-6)


def test_spatial_temporal_conversion_preserves_variance_and_matches_eq_4_10():
    u, gq = 20.0, 256e-6
    n = np.geomspace(0.011, 2.83, 50)
    f, gf = road.spatial_to_temporal(n, road.gq_spatial(n, gq), u)
    assert np.allclose(f, u * n)
    assert np.allclose(gf, gq * road.N0**2 * u / f**2)  # eq. 4.10
    assert np.allclose(gf, road.gq_temporal(f, u, gq))
    n2, gn2 = road.temporal_to_spatial(f, gf, u)
    assert np.allclose(n2, n) and np.allclose(gn2, road.gq_spatial(n, gq))
    # Gq(f) df = Gq(n) dn: same variance over corresponding bands
    fv = np.geomspace(0.011 * u, 2.83 * u, 100001)
    assert math.sqrt(np.trapezoid(road.gq_temporal(fv, u, gq), fv)) == pytest.approx(road.sigma_band(gq), rel=1e-5)


def test_velocity_and_acceleration_psds_eq_4_6_to_4_12():
    u, gq = 15.0, 64e-6
    n = np.array([0.02, 0.1, 1.0])
    assert np.allclose(road.gq_velocity_spatial(n, gq), (2 * np.pi * road.N0) ** 2 * gq)  # eq. 4.8: white
    assert np.allclose(road.gq_accel_spatial(n, gq), (2 * np.pi * n) ** 4 * road.gq_spatial(n, gq))
    f = u * n
    assert np.allclose(road.gq_velocity_temporal(u, gq), (2 * np.pi * f) ** 2 * road.gq_temporal(f, u, gq))
    assert np.allclose(road.gq_accel_temporal(f, u, gq), (2 * np.pi * f) ** 4 * road.gq_temporal(f, u, gq))
    # eq. 4.13 is eq. 4.10 written in omega; eq. 4.14 is -3 dB at omega0
    assert np.allclose(road.gq_omega(2 * np.pi * f, u, gq), road.gq_temporal(f, u, gq))
    w0 = 2 * np.pi * road.N_MIN * u
    assert road.gq_omega(w0, u, gq, w0) == pytest.approx(0.5 * road.gq_omega(w0, u, gq))


def test_bad_speed_is_a_value_error():
    with pytest.raises(ValueError, match="speed"):
        road.gq_temporal(1.0, 0.0, 64e-6)
    with pytest.raises(ValueError, match="speed"):
        road.filtered_white_noise(64e-6, -1.0, 100.0, 10.0, 0)


# One long record per generator: u = 10 m/s puts the band at 0.11-28.3 Hz; 2000 s at 200 Hz
# gives a bandwidth-time product of ~57 in the lowest 1/3 octave.
U, FS, T = 10.0, 200.0, 2000.0
GQ = road.GRADES["B"].gq_n0_m3
BAND = (road.N_MIN * U, road.N_MAX * U)


@pytest.fixture(scope="module")
def records():
    return {name: gen(GQ, U, FS, T, np.random.default_rng(7)) for name, gen in road.GENERATORS.items()}


def _target(name):
    if name == "filtered_white_noise":
        return lambda f: road.fwn_target_psd(f, U, GQ)
    return lambda f: road.gq_temporal(f, U, GQ)


@pytest.mark.parametrize("name", list(road.GENERATORS))
def test_generator_psd_matches_its_target_within_tolerance(records, name):
    e = road.psd_fit_error(records[name], FS, _target(name), BAND)
    assert e["bands"] >= 24
    assert e["mean_abs_db"] <= TOL["mean_abs_db"], e
    assert e["max_abs_db"] <= TOL["max_abs_db"], e
    assert e["rms_measured"] == pytest.approx(e["rms_target"], rel=0.03)


@pytest.mark.parametrize("name", ["harmonic_superposition", "inverse_fft"])
def test_band_limited_generators_give_the_table_rms(records, name):
    # the whole signal lives in 0.011-2.83 1/m: its RMS is Table 4.1's B (7.61 mm) within 2 %
    assert np.std(records[name]) == pytest.approx(road.GRADES["B"].sigma_table_m, rel=0.02)


def test_filtered_white_noise_is_first_order_not_n_minus_2(records):
    x = records["filtered_white_noise"]
    own = road.psd_fit_error(x, FS, _target("filtered_white_noise"), BAND)
    vs410 = road.psd_fit_error(x, FS, lambda f: road.gq_temporal(f, U, GQ), BAND)
    # against eq. 4.10 it is visibly low near n00 (eq. 4.14 is 3 dB down at n00)
    assert vs410["max_abs_db"] > own["max_abs_db"] + 1.0
    # above 10 n00 both targets agree to < 0.05 dB, so the fit there is the same
    hi_band = (10 * road.N_MIN * U, road.N_MAX * U)
    a = road.psd_fit_error(x, FS, _target("filtered_white_noise"), hi_band, nperseg=own["nperseg"])
    b = road.psd_fit_error(x, FS, lambda f: road.gq_temporal(f, U, GQ), hi_band, nperseg=own["nperseg"])
    assert abs(a["mean_abs_db"] - b["mean_abs_db"]) < 0.05
    # and its total variance is the closed form of eq. 4.14: pi n0^2 Gq / (2 n00)
    var = math.pi * road.N0**2 * GQ / (2 * road.N_MIN)
    assert np.var(x) == pytest.approx(var, rel=0.1)


def test_a_wrong_generator_fails_the_tolerance(records):
    # the check can fail: a road of grade C judged against grade B is 6 dB off
    e = road.psd_fit_error(2 * records["inverse_fft"], FS, _target("inverse_fft"), BAND)
    assert e["mean_abs_db"] > 5.5


@pytest.mark.parametrize("name", list(road.GENERATORS))
def test_generators_are_reproducible_by_seed(name):
    gen = road.GENERATORS[name]
    a = gen(GQ, U, 100.0, 20.0, 3)
    b = gen(GQ, U, 100.0, 20.0, np.random.default_rng(3))
    c = gen(GQ, U, 100.0, 20.0, 4)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_inverse_fft_delays_are_exact():
    fs = 100.0
    rows = road.inverse_fft_noise(lambda f: 1.0 / f**2, fs, 50.0, 1, (0.2, 20.0), delays_s=(0.0, 0.37, 1.0))
    # integer delay of 100 samples: row 2 is row 0 shifted
    assert np.allclose(rows[2][100:], rows[0][:-100], atol=1e-12)
    # fractional delay: matches band-limited interpolation closely
    t = np.arange(rows.shape[1]) / fs
    assert np.allclose(rows[1][100:-100], np.interp(t[100:-100] - 0.37, t, rows[0]), atol=0.02 * rows[0].std())


def test_band_limited_noise_has_its_band_and_unit_variance():
    fs = 500.0
    x = road.band_limited_noise(fs, 100.0, 0.1, 20.0, 0)
    assert np.std(x) == pytest.approx(1.0)
    spec = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(x.size, 1 / fs)
    outside = spec[(f < 0.1) | (f > 20.0)].sum() / spec.sum()
    assert outside < 1e-20
    with pytest.raises(ValueError, match="shape"):
        road.band_limited_noise(fs, 10.0, 0.1, 20.0, 0, shape="pink")


def test_bump_eq_4_44_and_its_peaks():
    h, length, u = 0.06, 0.1, 30 / 3.6
    t = np.linspace(-0.01, 0.03, 40001)
    x = road.bump(t, h, length, u)
    assert x.max() == pytest.approx(h, rel=1e-6)
    assert x[t < 0].max() == 0 and x[t > length / u].max() == 0
    assert road.bump(0.5 * length / u, h, length, u) == pytest.approx(h)
    p = road.bump_peaks(h, length, u)
    v = np.gradient(x, t)
    assert np.abs(v).max() == pytest.approx(p["velocity_mps"], rel=1e-3)
    assert p["velocity_mps"] == pytest.approx(15.708, rel=1e-4)  # the chapter's bump: pi h u / l
    a = np.gradient(v, t)
    assert np.abs(a).max() == pytest.approx(p["acceleration_mps2"], rel=1e-2)


def test_road_study_reports_rms_and_fit():
    r = road.road_study("A", 10.0, seed=1, duration=600.0, rate=128.0)
    assert r["rms_table_m"] == 3.81e-3
    assert abs(r["rms_analytic_vs_table_pct"]) < 0.2
    names = [g["name"] for g in r["generators"]]
    assert names == list(road.GENERATORS)
    for g in r["generators"]:
        assert g["psd_fit_error_db"] < 1.0
    assert r["psd_fit_error_db"] == max(g["psd_fit_error_db"] for g in r["generators"])
