"""Drive profiles: limits (swept around each boundary), bumps, ramps, wheelbase delay, CSV."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import road
from rig import CORNERS
from rig.errors import ConfigError, ProfileError
from rig.profiles.drive import (
    CHAPTER_WHEELBASE_M,
    DEFAULT_BUMP,
    DriveProfile,
    PostLimits,
    check_limits,
    load_csv,
    make_profile,
    profile_names,
    ramp_window,
    save_csv,
)

RATE = 500.0
LIM = PostLimits()


def _sine(peak_m: float, f_hz: float, rate: float = RATE, seconds: float = 4.0) -> DriveProfile:
    """A sine with whole periods (so it starts and ends at 0 and the edges add no jump)."""
    n = int(round(seconds * rate)) + 1
    t = np.arange(n) / rate
    x = peak_m * np.sin(2 * np.pi * f_hz * t)
    return DriveProfile(rate, np.column_stack([x, x * 0.5, x * 0.5, x * 0.5]), {"name": "sine"})


# ---- limits: dense sweeps around each boundary ------------------------------------------

@pytest.mark.parametrize("ratio", [0.98, 0.995, 0.9999, 1.0001, 1.005, 1.02])
def test_stroke_boundary(ratio):
    prof = DriveProfile(RATE, np.zeros((1001, 4)))
    prof.x[500, 2] = ratio * LIM.stroke_m  # a spike: breaks velocity too, so use wide v/a limits
    lim = PostLimits(stroke_m=LIM.stroke_m, velocity_mps=100.0, acceleration_mps2=1e6)
    if ratio <= 1.0:
        check_limits(prof, lim)
    else:
        with pytest.raises(ProfileError, match=r"stroke limit 100 mm at t=1\.000 s on RL"):
            check_limits(prof, lim)


@pytest.mark.parametrize("ratio", [0.97, 0.99, 0.999, 1.001, 1.01, 1.03])
def test_velocity_boundary(ratio):
    f = 4.0  # 1.5 m/s needs 60 mm at 4 Hz: inside the stroke
    base = _sine(0.01, f)
    vpeak = np.abs(base.derivatives()[0][:, 0]).max()
    prof = _sine(0.01 * ratio * LIM.velocity_mps / vpeak, f)
    lim = PostLimits(acceleration_mps2=1e4)
    if ratio < 1.0:
        check_limits(prof, lim)
    else:
        with pytest.raises(ProfileError, match=r"velocity limit 1.5 m/s at t=\S+ s on FL"):
            check_limits(prof, lim)


@pytest.mark.parametrize("ratio", [0.97, 0.99, 0.999, 1.001, 1.01, 1.03])
def test_acceleration_boundary(ratio):
    f = 12.5
    base = _sine(0.001, f)
    apeak = np.abs(base.derivatives()[1][:, 0]).max()
    prof = _sine(0.001 * ratio * LIM.acceleration_mps2 / apeak, f)
    if ratio < 1.0:
        check_limits(prof)
    else:
        with pytest.raises(ProfileError, match=r"acceleration limit 150 m/s\^2 at t=\S+ s on FL"):
            check_limits(prof)


def test_limit_message_names_first_time_and_corner():
    x = np.zeros((1001, 4))
    x[700:, 3] = 0.0  # RR quiet
    x[600, 1] = 0.15  # FR over stroke at t=1.2 s
    x[800, 0] = 0.15  # FL later
    with pytest.raises(ProfileError) as e:
        check_limits(DriveProfile(RATE, x), PostLimits(velocity_mps=1e3, acceleration_mps2=1e7))
    assert "at t=1.200 s on FR" in str(e.value)
    assert "\n" not in str(e.value)


def test_limits_are_validated_against_the_dbc():
    with pytest.raises(ConfigError, match="DBC setpoint range"):
        PostLimits(stroke_m=0.25)
    PostLimits(stroke_m=0.2)  # inside +-204.75 mm
    with pytest.raises(ConfigError, match="velocity_mps"):
        PostLimits(velocity_mps=0.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_refused(bad):
    x = np.zeros((100, 4))
    x[42, 2] = bad
    with pytest.raises(ProfileError, match=r"on RL at t=0\.0840 s"):
        DriveProfile(RATE, x)


# ---- bumps -------------------------------------------------------------------------------

def test_chapter_bump_is_refused_naming_the_velocity_limit():
    with pytest.raises(ProfileError) as e:
        make_profile("chapter-bump", rate=RATE)
    msg = str(e.value)
    assert msg.startswith("profile breaks the post velocity limit 1.5 m/s at t=")
    assert "on FL" in msg
    peak = float(msg.split("(peak ")[1].split(" m/s")[0])
    assert 14.0 < peak < 16.0  # sampled; analytic pi h u / l = 15.7 m/s
    # also at 1 kHz and with a 1.0 m/s post
    with pytest.raises(ProfileError, match="velocity limit 1 m/s"):
        make_profile("chapter-bump", rate=1000.0, limits=PostLimits(velocity_mps=1.0))


def test_default_bump_is_accepted_and_as_documented():
    p = make_profile("bump", rate=RATE)
    pk = p.peaks()["FL"]
    assert pk["disp_m"] == pytest.approx(DEFAULT_BUMP["height_m"], rel=1e-4)
    ana = road.bump_peaks(DEFAULT_BUMP["height_m"], DEFAULT_BUMP["length_m"], DEFAULT_BUMP["speed_mps"])
    assert (DEFAULT_BUMP["height_m"], DEFAULT_BUMP["length_m"], DEFAULT_BUMP["speed_mps"] * 3.6) == (0.05, 0.5, 5.0)
    assert pk["vel_mps"] == pytest.approx(ana["velocity_mps"], rel=0.01)
    assert pk["vel_mps"] < LIM.velocity_mps / 3  # margin
    assert pk["acc_mps2"] < LIM.acceleration_mps2 / 10
    # its pulse (l/u = 0.36 s) has its energy below ~5.5 Hz, i.e. around the ~1.2 Hz body mode
    assert 0.2 < p.metadata["analytic_peaks"]["duration_s"] < 0.6
    # left and right the same
    assert np.array_equal(p.corner("FL"), p.corner("FR")) and np.array_equal(p.corner("RL"), p.corner("RR"))


@pytest.mark.parametrize("speed_kmh,rate", [(5.0, 500.0), (10.0, 1000.0), (7.3, 500.0)])
def test_bump_wheelbase_delay(speed_kmh, rate):
    u = speed_kmh / 3.6
    p = make_profile("bump", rate=rate, speed_mps=u)
    delay = CHAPTER_WHEELBASE_M / u
    assert p.metadata["wheelbase_delay_s"] == pytest.approx(delay)
    t = p.t
    # the rear equals the analytic front bump delayed by wheelbase/speed, at every sample
    t_f = p.metadata["t_front_s"]
    assert np.allclose(p.corner("RL"), road.bump(t - t_f - delay, 0.05, 0.5, u), atol=1e-12)
    assert np.allclose(p.corner("FL"), road.bump(t - t_f, 0.05, 0.5, u), atol=1e-12)
    # centroid of the rear pulse minus the front's = the delay (to a sample)
    cf = (t * p.corner("FL")).sum() / p.corner("FL").sum()
    cr = (t * p.corner("RR")).sum() / p.corner("RR").sum()
    assert cr - cf == pytest.approx(delay, abs=1 / rate)


def test_bump_too_short_duration_refused():
    with pytest.raises(ProfileError, match="too short for the rear bump"):
        make_profile("bump", duration=3.0)


# ---- ramps -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["random", "iso-B", "sweep", "bump"])
def test_ramp_starts_and_ends_at_rest_with_continuous_velocity(name):
    p = make_profile(name, rate=RATE, seed=3)
    v, _ = p.derivatives()
    assert np.all(p.x[0] == 0) and np.all(np.abs(p.x[-1]) < 1e-15)
    # velocity continuous from rest: the first and last steps are tiny compared with the peak
    peak_v = np.abs(v).max()
    assert np.abs(v[:3]).max() < 5e-3 * peak_v + 1e-12
    assert np.abs(v[-3:]).max() < 5e-3 * peak_v + 1e-12
    # no velocity jump anywhere: the largest step of v is bounded by the acceleration limit
    assert np.abs(np.diff(v, axis=0)).max() * RATE <= LIM.acceleration_mps2


def test_ramp_window_shape():
    w = ramp_window(1001, 100.0, 1.0)
    assert w[0] == 0 and w[-1] == pytest.approx(0, abs=1e-15)
    assert w[50] == pytest.approx(0.5) and np.all(w[100:901] == 1.0)
    assert np.all(np.diff(w[:101]) >= 0)
    with pytest.raises(ProfileError, match="shorter than the two ramps"):
        ramp_window(101, 100.0, 1.0)


# ---- random, ISO, sweep ----------------------------------------------------------------

def test_random_amplitude_is_the_peak_and_band_is_0p1_to_20_hz():
    p = make_profile("random", duration=30.0, rate=RATE, seed=1)
    for c in CORNERS:
        x = p.corner(c)
        assert np.abs(x).max() == pytest.approx(0.010, rel=1e-12)
        mid = x[int(1.5 * RATE):-int(1.5 * RATE)]  # away from the ramps
        spec = np.abs(np.fft.rfft(mid * np.hanning(mid.size))) ** 2
        f = np.fft.rfftfreq(mid.size, 1 / RATE)
        assert spec[f > 25.0].sum() / spec.sum() < 1e-4
    rms = make_profile("random", duration=30.0, rate=RATE, seed=1, amplitude_m=0.002, amplitude_kind="rms")
    assert np.sqrt(np.mean(rms.corner("FL") ** 2)) == pytest.approx(0.002)
    # posts independent
    assert abs(np.corrcoef(p.corner("FL"), p.corner("RR"))[0, 1]) < 0.2


def test_random_reproducible_by_seed():
    a = make_profile("random", seed=5)
    b = make_profile("random", seed=5)
    c = make_profile("random", seed=6)
    assert np.array_equal(a.x, b.x) and not np.allclose(a.x, c.x)


def test_iso_wheelbase_delay_and_tracks():
    u = 12.5  # delay 3.1/12.5 = 0.248 s = 124 samples at 500 Hz
    p = make_profile("iso-B", duration=20.0, rate=RATE, seed=2, speed_mps=u)
    k = 124
    mid = slice(int(1.5 * RATE), int(18.5 * RATE))
    fl, rl = p.corner("FL"), p.corner("RL")
    # between the ramps, rear(t) = front(t - wheelbase/u)
    idx = np.arange(p.n)[mid]
    assert np.allclose(rl[idx], fl[idx - k], atol=1e-9)
    assert np.allclose(p.corner("RR")[idx], p.corner("FR")[idx - k], atol=1e-9)
    # left and right independent by default, identical with coherence 1
    assert abs(np.corrcoef(fl[mid], p.corner("FR")[mid])[0, 1]) < 0.3
    same = make_profile("iso-B", duration=20.0, rate=RATE, seed=2, speed_mps=u, coherence=1.0)
    assert np.allclose(same.corner("FL"), same.corner("FR"))


def test_iso_fractional_delay():
    u = 20.0  # 0.155 s = 77.5 samples
    p = make_profile("iso-A", duration=20.0, rate=RATE, seed=4, speed_mps=u)
    t = p.t
    mid = (t > 1.5) & (t < 18.5)
    shifted = np.interp(t[mid] - CHAPTER_WHEELBASE_M / u, t, p.corner("FL"))
    err = np.abs(shifted - p.corner("RL")[mid]).max()
    assert err < 0.01 * np.abs(p.corner("FL")).max()  # linear interpolation error only


def test_iso_rms_follows_grade_between_the_ramps():
    u = 20.0
    for g in "AB":
        p = make_profile(f"iso-{g}", duration=60.0, rate=RATE, seed=0, speed_mps=u)
        mid = p.corner("FL")[int(1.5 * RATE):-int(1.5 * RATE)]
        lo, hi = p.metadata["band_hz"]
        assert (lo, hi) == (pytest.approx(0.011 * u), 20.0)
        assert np.std(mid) == pytest.approx(p.metadata["sigma_band_m"], rel=0.15)


def test_iso_high_grades_are_refused():
    with pytest.raises(ProfileError, match=r"post (stroke|velocity) limit"):
        make_profile("iso-E", seed=0)


def test_sweep_respects_its_velocity_and_acceleration_caps():
    p = make_profile("sweep", rate=1000.0, f_start_hz=0.5, f_end_hz=25.0, amplitude_m=0.05,
                     max_velocity_mps=0.6, max_acceleration_mps2=100.0)
    pk = p.peaks()["FL"]
    assert pk["disp_m"] <= 0.05 + 1e-12
    assert pk["vel_mps"] <= 0.6 * 1.02
    assert pk["acc_mps2"] <= 100.0 * 1.05
    # without the caps the same sweep is refused
    with pytest.raises(ProfileError, match="velocity limit"):
        make_profile("sweep", rate=1000.0, f_end_hz=25.0, amplitude_m=0.05, max_velocity_mps=None,
                     max_acceleration_mps2=None)


# ---- CSV --------------------------------------------------------------------------------

def test_csv_round_trip_is_exact(tmp_path):
    p = make_profile("iso-B", duration=5.0, rate=RATE, seed=9)
    path = save_csv(p, tmp_path / "d.csv")
    q = load_csv(path)
    assert q.rate_hz == pytest.approx(RATE, rel=1e-12)
    assert np.array_equal(q.x, p.x)
    assert q.metadata["grade"] == "B" and q.metadata["seed"] == 9
    assert path.read_text().splitlines()[2] == "t_s,FL_m,FR_m,RL_m,RR_m"
    r = make_profile(str(path), rate=RATE)
    assert np.array_equal(r.x, p.x)


def test_csv_in_mm_and_reordered_columns(tmp_path):
    path = tmp_path / "mm.csv"
    rows = ["t_s,RR_mm,FL_mm,FR_mm,RL_mm"] + [f"{k / 100},{k},{-k},0,0" for k in range(5)] + ["0.05,0,0,0,0"]
    path.write_text("\n".join(rows) + "\n")
    p = load_csv(path)
    assert p.rate_hz == pytest.approx(100.0)
    assert p.corner("RR")[3] == pytest.approx(0.003) and p.corner("FL")[3] == pytest.approx(-0.003)


def _write(tmp_path, body: str):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    return path


@pytest.mark.parametrize("body,match", [
    ("t,FL,FR,RL,RR\n0,0,0,0,0\n", "line 1: header must be t_s,FL_m"),
    ("t_s,FL_m,FR_m,RL_m\n0,0,0,0\n", "line 1: header must be"),
    ("t_s,FL_m,FR_m,RL_m,RR_in\n0,0,0,0,0\n", "line 1: header must be"),
    ("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.002,0,0,0\n", "line 3: expected 5 values, got 4"),
    ("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.002,0,x,0,0\n", "line 3: not a number"),
    ("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.002,0,nan,0,0\n", "line 3: FR_m is nan"),
    ("# c\nt_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.002,0,0,0,0\n0.003,0,0,0,0\n0.006,0,0,0,0\n", "line 5: time is not uniform"),
    ("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.002,0,0,0,0\n0.001,0,0,0,0\n0.006,0,0,0,0\n", "line 4: time does not increase"),
    ("t_s,FL_m,FR_m,RL_m,RR_m\n0.5,0,0,0,0\n0.502,0,0,0,0\n", "line 2: time must start at 0"),
    ("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n", "needs at least 2 samples"),
    ("# only comments\n", "no header line"),
    ("# metadata: {oops\nt_s,FL_m,FR_m,RL_m,RR_m\n", "line 1: metadata is not valid JSON"),
])
def test_bad_csv_rejected_with_one_line_naming_the_line(tmp_path, body, match):
    with pytest.raises(ProfileError, match=match) as e:
        load_csv(_write(tmp_path, body))
    assert "\n" not in str(e.value)


def test_csv_not_at_rest_refused_by_make_profile(tmp_path):
    path = _write(tmp_path, "t_s,FL_m,FR_m,RL_m,RR_m\n0,0.01,0,0,0\n0.002,0.01,0,0,0\n0.004,0,0,0,0\n")
    with pytest.raises(ProfileError, match=r"does not start at rest \(FL = 10.00 mm"):
        make_profile(str(path), rate=None)


def test_missing_file_and_unknown_name():
    with pytest.raises(ProfileError, match="cannot read drive file"):
        make_profile("/nonexistent/drive.csv")
    with pytest.raises(ProfileError, match="unknown profile 'bumpy'"):
        make_profile("bumpy")
    with pytest.raises(ProfileError, match="profile bump:"):
        make_profile("bump", amplitude_m=0.01)  # bump takes height_m, not amplitude_m


# ---- resampling --------------------------------------------------------------------------

def test_resample_keeps_span_and_shape(tmp_path):
    p = make_profile("bump", rate=1000.0)
    q = p.resample(500.0)
    assert q.rate_hz == 500.0 and q.duration_s == pytest.approx(p.duration_s, abs=1e-3)
    assert np.allclose(q.x, p.x[::2], atol=1e-12)  # every other sample, PCHIP passes through knots
    r = p.resample(333.0)
    assert np.abs(r.x).max() <= np.abs(p.x).max() + 1e-15  # no overshoot
    assert np.allclose(r.corner("FL"), np.interp(r.t, p.t, p.corner("FL")), atol=2e-4)
    # a file at 1 kHz loaded at the 500 Hz loop rate
    path = save_csv(p, tmp_path / "b.csv")
    assert make_profile(str(path), rate=500.0).rate_hz == 500.0


def test_names_and_sample_accessor():
    assert {"bump", "chapter-bump", "random", "random-road", "sweep", *(f"iso-{g}" for g in "ABCDEFGH")} == set(profile_names())
    p = make_profile("bump")
    assert np.array_equal(p.sample(-1), np.zeros(4)) and np.array_equal(p.sample(p.n), np.zeros(4))
    k = int(round((p.metadata["t_front_s"] + 0.5 * 0.5 / (5 / 3.6)) * p.rate_hz))
    assert p.sample(k)[0] == pytest.approx(0.05, rel=1e-3)
    assert math.isclose(p.duration_s, p.metadata["duration_s"], abs_tol=1e-9)


def test_short_runs_get_a_shorter_ramp_and_explicit_ramps_are_kept():
    p = make_profile("random", duration=2.0, seed=0)
    assert p.metadata["ramp_s"] == 0.5
    assert p.x[0].tolist() == [0, 0, 0, 0] and np.abs(p.x[-1]).max() < 1e-15
    assert make_profile("random", duration=20.0, seed=0).metadata["ramp_s"] == 1.0
    assert make_profile("random", duration=20.0, seed=0, ramp_s=3.0).metadata["ramp_s"] == 3.0
    with pytest.raises(ProfileError, match="shorter than the two ramps"):
        make_profile("random", duration=2.0, seed=0, ramp_s=1.5)
