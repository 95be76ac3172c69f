"""Report metrics on signals with known answers, and a report from a synthetic log."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig import CORNERS
from rig.logs.mcaplog import McapLog
from rig.logs.metrics import corner_metrics, peak, response, rms, settling_time
from rig.logs.report import build_report

RATE = 500.0


def test_rms_and_peak_of_a_sine():
    t = np.arange(0, 10, 1 / RATE)
    x = 0.3 + 2.0 * np.sin(2 * np.pi * 1.5 * t)
    assert rms(x) == pytest.approx(2.0 / math.sqrt(2), rel=1e-3)
    assert peak(np.concatenate([np.full(500, 0.3), x])) == pytest.approx(2.0, rel=1e-3)


def test_settling_time_of_a_decaying_oscillation():
    t = np.arange(0, 6, 1 / RATE)
    onset = 1.0
    post = np.where(t >= onset, 0.05, 0.0)
    tau = 0.4
    x = np.where(t >= onset, np.exp(-(t - onset) / tau) * np.cos(2 * np.pi * 2 * (t - onset)), 0.0)
    ts = settling_time(x, post, RATE)
    # envelope below 5 %: tau ln 20 = 1.198 s; the last crossing of the cosine is a bit earlier
    assert 1.0 < ts <= 1.2 + 1 / RATE
    assert settling_time(x, np.zeros_like(t), RATE) is None


def test_response_peaks_at_the_resonance():
    rng = np.random.default_rng(0)
    n = int(60 * RATE)
    post = rng.standard_normal(n) * 1e-3
    # a lightly damped 2 Hz mode driven by the post (discrete resonator)
    w, z, dt = 2 * np.pi * 2.0, 0.1, 1 / RATE
    y = np.zeros(n)
    v = 0.0
    for k in range(1, n):
        a = -2 * z * w * v - w * w * y[k - 1] + w * w * post[k]
        v += a * dt
        y[k] = y[k - 1] + v * dt
    f, h = response(post, y, RATE)
    keep = (f > 0.3) & (f < 20)
    assert f[keep][np.argmax(h[keep])] == pytest.approx(2.0, abs=0.3)


def _synthetic_log(path, n=2000):
    log = McapLog(path, "rigvbus:synthetic", {"controller": "I", "rate_hz": RATE, "plant": "quarter",
                                              "profile": {"name": "bump"}, "config": {}})
    t0 = 100.0
    for k in range(n):
        t = t0 + k / RATE
        x0 = 0.05 if 500 <= k < 600 else 0.0
        acc = 3.0 * math.exp(-(k - 500) / 100) * math.sin(k / 10) if k >= 500 else 0.0
        values = {}
        for c in CORNERS:
            values.update({f"POST_DISP_{c}": x0 if c == "FL" else 0.0, f"BODY_ACCEL_{c}": acc if c == "FL" else 0.0,
                           f"DEFLECTION_{c}": 0.0, f"TYRE_LOAD_{c}": 10 * acc, f"WHEEL_ACCEL_{c}": 0.0})
        log.write("sample", t, {"sample": k, "counter": k % 16, "missing": [], **values})
        log.write("command", t, {"kind": "sample", "mode": "RUN", "sample": k, "step": k, "echo": k % 16,
                                 **{f"current_{c}": 0.1 for c in CORNERS}, **{f"drive_{c}": x0 for c in CORNERS}})
    log.close(summary={"exit_reason": "completed"}, t=t0 + n / RATE)


def test_report_of_a_synthetic_bump_log(tmp_path):
    path = tmp_path / "syn.mcap"
    _synthetic_log(path)
    rep = build_report(path, tmp_path / "out")
    assert rep["corners"] == ["FL"] and rep["run_samples"] == 2000
    m = rep["metrics"]["FL"]
    expected = max(abs(3.0 * math.exp(-(k - 500) / 100) * math.sin(k / 10)) for k in range(500, 2000))
    assert m["body_accel_peak"] == pytest.approx(expected, rel=1e-4)
    assert m["tyre_load_peak"] == pytest.approx(10 * expected, rel=1e-4)
    # envelope 3 exp(-k/100) under 5 % of its peak after ~100 ln 20 = 300 samples = 0.6 s
    assert 0.45 < m["body_accel_settling_s"] < 0.65
    assert len(rep["plots"]) == 3
    h = corner_metrics({"post_disp_FL": [0.0] * 10, "body_accel_FL": [1.0, -1.0] * 5,
                        "deflection_FL": [0.0] * 10, "tyre_load_FL": [0.0] * 10}, RATE)
    assert h["FL"]["body_accel_rms"] == pytest.approx(1.0)


def test_response_is_blank_where_the_post_does_not_move():
    """Above a band-limited drive the H1 ratio is noise over noise: it must not be plotted."""
    import numpy as np

    from rig.logs.metrics import response
    from rig.profiles.drive import random_profile

    rate = 500.0
    post = random_profile(20.0, rate, np.random.default_rng(0), f_hi_hz=20.0).x[:, 0]
    rng = np.random.default_rng(1)
    accel = np.convolve(post, [0.5, 0.3, 0.2], mode="same") * 100 + rng.normal(0, 0.01, post.size)
    f, h = response(post, accel, rate)
    assert np.all(np.isnan(h[f > 22.0]))
    assert np.all(np.isfinite(h[(f > 1.0) & (f < 18.0)]))
