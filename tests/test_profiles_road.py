"""The road-like random drive `random-road`: ISO 8608 n^-2 displacement spectrum at 72 km/h,
band-limited to the rig band 0.1-20 Hz, beside the flat-displacement `random` drive."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from controllers import road
from rig.profiles.drive import CHAPTER_WHEELBASE_M, make_profile

RATE = 500.0


def _psd(x):
    return signal.welch(x, fs=RATE, nperseg=4096)


def test_road_random_spectrum_is_n_minus_2_over_the_rig_band():
    p = make_profile("random-road", duration=120.0, seed=3)
    u = p.metadata["speed_mps"]
    assert u == 20.0 and p.metadata["band_hz"] == [pytest.approx(0.1), pytest.approx(20.0)]
    mid = p.corner("FL")[int(1.5 * RATE):-int(1.5 * RATE)]
    f, pxx = _psd(mid)
    band = (f > 0.5) & (f < 15.0)
    slope = np.polyfit(np.log(f[band]), np.log(pxx[band]), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.15)
    # level: Gq(f) = Gq(n0) n0^2 u / f^2 of grade B (Table 4.1), within the Welch scatter
    want = road.gq_temporal(f[band], u, road.grade("B").gq_n0_m3)
    assert np.median(pxx[band] / want) == pytest.approx(1.0, rel=0.2)
    # nothing above the rig band
    assert pxx[f > 22.0].sum() < 1e-6 * pxx.sum()


def test_road_random_against_the_flat_drive_at_body_mode_and_wheel_hop():
    """The reason for the road-like drive: more energy at the 1.2 Hz body mode, less at the
    11 Hz wheel hop than the flat-displacement 10 mm drive (the issue's 13 dB / 6 dB)."""
    road_p = make_profile("random-road", duration=60.0, seed=1).corner("FL")
    flat = make_profile("random", duration=60.0, seed=1).corner("FL")
    f, pr = _psd(road_p)
    _, pf = _psd(flat)

    def db(lo, hi):
        sel = (f >= lo) & (f <= hi)
        return 10 * np.log10(pr[sel].mean() / pf[sel].mean())

    assert db(1.0, 1.5) > 8.0
    assert db(9.0, 13.0) < -3.0


def test_road_random_rear_follows_front_by_the_wheelbase_and_sides_are_independent():
    p = make_profile("random-road", duration=120.0, seed=2)
    t = p.t
    mid = (t > 1.5) & (t < 118.5)
    shifted = np.interp(t[mid] - CHAPTER_WHEELBASE_M / 20.0, t, p.corner("FL"))
    assert np.abs(shifted - p.corner("RL")[mid]).max() < 0.01 * np.abs(p.corner("FL")).max()
    assert abs(np.corrcoef(p.corner("FL")[mid], p.corner("FR")[mid])[0, 1]) < 0.3
    assert not np.allclose(make_profile("random-road", seed=4).x, make_profile("random-road", seed=5).x)


def test_profile_help_lists_the_road_drive_and_says_how_random_is_read():
    out = subprocess.run([sys.executable, "-m", "rig.cli", "profile", "--help"], capture_output=True,
                         text=True, timeout=60).stdout
    flat = " ".join(out.split())
    assert "random-road" in flat and "ISO 8608" in flat and "flat displacement PSD" in flat


def test_road_random_speed_option_through_the_cli(tmp_path):
    out = subprocess.run([sys.executable, "-m", "rig.cli", "profile", "random-road", "--speed", "36",
                          "--check-only", "--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    bad = subprocess.run([sys.executable, "-m", "rig.cli", "profile", "random-road", "--amplitude", "0.01",
                          "--check-only"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr and "--amplitude" in bad.stderr
