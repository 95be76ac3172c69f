"""Step-lag analysis and Bingham least squares on synthetic bench records (no bus)."""

import numpy as np
import pytest

from controllers.identification import (
    NoResponseError,
    analyse_step,
    expected_step_times,
    fit_bingham,
    lag_model_from_steps,
    summarise_lags,
)
from controllers.params import AUTOMOTIVE_DAMPER, CHAPTER_DAMPER, LagParams


def synthetic_step(lag, damper, i0, i1, rate=500.0, phase=0.0, noise=0.5, seed=0, hold=0.4):
    """Force record of a current step at t_cmd through dead time + first-order lag, sampled at rate."""
    rng = np.random.default_rng(seed)
    t = np.arange(-hold, hold, 1.0 / rate) + phase / rate
    rising = i1 > i0
    dead = lag.dead_time_rise if rising else lag.dead_time_fall
    tc = lag.time_constant_rise if rising else lag.time_constant_fall
    after = t - dead
    current = np.where(after > 0, i1 + (i0 - i1) * np.exp(-np.clip(after, 0, None) / tc), i0)
    velocity = 0.004
    force = damper.cs * velocity + damper.a1 * current**2 + damper.a2 * current + damper.a3
    force = np.round(force + rng.normal(0, noise, t.size))  # 1 N DBC resolution
    return t, force


@pytest.mark.parametrize("damper", [AUTOMOTIVE_DAMPER, CHAPTER_DAMPER], ids=["automotive", "chapter"])
@pytest.mark.parametrize(
    "lag",
    [LagParams(), LagParams(0.004, 0.010, 0.012, 0.020), LagParams(0.015, 0.006, 0.002, 0.030)],
    ids=["default", "asym", "long-dead"],
)
@pytest.mark.parametrize("i0,i1", [(0.0, 1.0), (2.0, 0.0), (0.0, 0.5)])
def test_response_times_within_half_ms(damper, lag, i0, i1):
    """Mean over 5 repeats at random sample phases, as `rig identify-lag` reports it.

    The chapter's damper's 0-0.5 A step changes the force by only 30 N, so a single step with
    1 N resolution is good to about 1 ms; the mean of 5 is within 0.5 ms.
    """
    expected = expected_step_times(lag, damper, i0, i1)
    rng = np.random.default_rng(7)
    steps = []
    for seed in range(5):
        t, force = synthetic_step(lag, damper, i0, i1, phase=rng.uniform(), seed=seed)
        steps.append(analyse_step(t, force, 0.0, i0, i1))
    for name in ("t10", "t63", "t90"):
        mean = np.mean([getattr(s, name) for s in steps])
        assert mean == pytest.approx(expected[name], abs=5e-4), name


def test_fopdt_fit_recovers_linear_case():
    # With a1 = 0 and a2 > 0 the force is linear in current, so the force response is exactly
    # dead time + first order and the fit must return the configured figures.
    from controllers.params import BinghamParams

    linear = BinghamParams(cs=400.0, a1=0.0, a2=1000.0, a3=100.0)
    lag = LagParams(0.008, 0.013, 0.010, 0.016)
    t, force = synthetic_step(lag, linear, 0.0, 1.5, noise=0.5)
    step = analyse_step(t, force, 0.0, 0.0, 1.5)
    assert step.dead_time == pytest.approx(0.008, abs=5e-4)
    assert step.time_constant == pytest.approx(0.013, abs=5e-4)
    assert step.fit_rms < 0.02


def test_no_response_refused():
    t = np.arange(-0.4, 0.4, 0.002)
    force = np.full(t.size, 300.0) + np.random.default_rng(1).normal(0, 0.5, t.size)
    with pytest.raises(NoResponseError, match="did not respond"):
        analyse_step(t, force, 0.0, 0.0, 1.0)


def test_summary_and_lag_model_rise_fall():
    lag = LagParams(0.004, 0.010, 0.012, 0.020)
    steps = []
    for seed in range(3):
        for i0, i1 in ((0.0, 1.0), (1.0, 0.0)):
            t, f = synthetic_step(lag, AUTOMOTIVE_DAMPER, i0, i1, seed=seed, phase=seed * 0.3)
            steps.append(analyse_step(t, f, 0.0, i0, i1))
    summary = summarise_lags(steps)
    assert set(summary) == {"0-1.0A", "1.0-0A"}
    assert summary["0-1.0A"]["n"] == 3
    assert summary["1.0-0A"]["t63"]["mean"] > summary["0-1.0A"]["t63"]["mean"]
    model = lag_model_from_steps(steps)
    assert model.total_fall > model.total_rise


def test_bingham_fit_recovers_parameters_with_noise():
    rng = np.random.default_rng(3)
    t = np.arange(0, 4, 0.002)
    vel, cur, frc = [], [], []
    for current in (0.0, 0.5, 1.0, 1.5, 2.0):
        v = 0.157 * np.sin(2 * np.pi * 1.0 * t)
        f = AUTOMOTIVE_DAMPER.cs * v + AUTOMOTIVE_DAMPER.coulomb_force(current) * np.sign(v)
        vel.append(np.round((v + rng.normal(0, 1e-4, t.size)) * 1e4) / 1e4)
        cur.append(np.full(t.size, current))
        frc.append(np.round(f + rng.normal(0, 1.0, t.size)))
    fit = fit_bingham(np.concatenate(vel), np.concatenate(cur), np.concatenate(frc))
    for name in ("cs", "a1", "a2", "a3"):
        assert getattr(fit, name) == pytest.approx(getattr(AUTOMOTIVE_DAMPER, name), rel=0.05), name
    assert fit.r_squared > 0.99


def test_bingham_fit_needs_three_currents():
    v = np.linspace(-0.2, 0.2, 100)
    with pytest.raises(ValueError, match="3 or more currents"):
        fit_bingham(v, np.where(v > 0, 0.0, 1.0), v * 100)
