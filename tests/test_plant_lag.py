"""Coil-current lag: pure delay then first-order lag, rising and falling apart (Table 4.4)."""
from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.params import LagParams
from rig.plant.lag import CoilLag

LAG = LagParams(dead_time_rise=0.008, time_constant_rise=0.013, dead_time_fall=0.010, time_constant_fall=0.016)


def response(lag: LagParams, i0: float, i1: float, times, t_step=0.0, dt=0.002):
    coil = CoilLag(lag, current=i0)
    coil.command(t_step, i1)
    out = []
    for t in times:
        out.append(coil.advance(t))
    return out


def test_rising_step_is_dead_time_plus_exponential():
    ts = [k * 0.001 for k in range(1, 100)]
    got = response(LAG, 0.0, 2.0, ts)
    for t, i in zip(ts, got):
        expected = 0.0 if t <= 0.008 else 2.0 * (1 - math.exp(-(t - 0.008) / 0.013))
        assert i == pytest.approx(expected, abs=1e-12)
    # 63 % at dead time + time constant (the "about 21 ms rising")
    assert got[20] == pytest.approx(2.0 * (1 - math.exp(-1)), abs=1e-12)  # t = 21 ms


def test_falling_step_uses_fall_values():
    ts = [k * 0.001 for k in range(1, 100)]
    got = response(LAG, 1.5, 0.0, ts)
    for t, i in zip(ts, got):
        expected = 1.5 if t <= 0.010 else 1.5 * math.exp(-(t - 0.010) / 0.016)
        assert i == pytest.approx(expected, abs=1e-12)


def test_exact_whatever_the_step_grid():
    """Dead times that are not multiples of the sample period are exact: the result does not
    depend on how the time axis is cut."""
    lag = LagParams(0.0093, 0.0071, 0.0127, 0.0202)
    a = CoilLag(lag)
    b = CoilLag(lag)
    a.command(0.0, 1.0)
    b.command(0.0, 1.0)
    a.command(0.05, 0.25)
    b.command(0.05, 0.25)
    for k in range(1, 61):
        a.advance(k * 0.002)
    for k in range(1, 181):
        b.advance(k * 0.002 / 3)
    assert a.i == pytest.approx(b.i, abs=1e-12)
    t = 0.12
    # rising from 9.3 ms; the down step given at 50 ms takes effect after the fall dead time,
    # at 62.7 ms: the coil keeps rising toward 1 A until then, then falls
    i_at_fall = 1.0 * (1 - math.exp(-(0.05 + 0.0127 - 0.0093) / 0.0071))
    expected_fall = 0.25 + (i_at_fall - 0.25) * math.exp(-(t - 0.05 - 0.0127) / 0.0202)
    assert a.i == pytest.approx(expected_fall, abs=1e-12)


def test_fall_dead_time_shorter_than_rise_is_not_undone():
    """Td_rise > Td_fall: a down step must start falling after Td_fall and not be pulled back
    up by the older command while Td_rise runs (found by the bench lag identification)."""
    lag = LagParams(0.012, 0.008, 0.006, 0.022)
    coil = CoilLag(lag, current=1.0)
    coil.command(0.0, 0.0)
    assert coil.advance(0.0059) == 1.0
    i_mid = coil.advance(0.011)
    assert i_mid == pytest.approx(math.exp(-(0.011 - 0.006) / 0.022), abs=1e-12)
    assert coil.advance(0.04) == pytest.approx(math.exp(-(0.04 - 0.006) / 0.022), abs=1e-12)


def test_falling_command_holds_between_the_two_dead_times():
    """After a down step, the rise-delayed target already fell but the fall delay has not run
    out: the current holds (no response before the fall dead time)."""
    coil = CoilLag(LAG, current=1.0)
    coil.command(0.0, 0.0)
    assert coil.advance(0.0095) == 1.0
    assert coil.advance(0.0101) < 1.0


def test_zero_time_constant_is_a_pure_delay_and_settles():
    coil = CoilLag(LagParams(0.004, 0.0, 0.006, 0.0))
    coil.command(0.0, 1.2)
    assert coil.advance(0.0039) == 0.0
    assert coil.advance(0.0041) == 1.2
    coil.command(0.01, 0.3)
    assert coil.advance(0.0159) == 1.2
    assert coil.advance(0.0161) == 0.3
    coil.advance(1.0)
    assert coil._pending is False and coil.i == 0.3


def _reference(lag: LagParams, i0: float, changes, t_end: float) -> float:
    """Straightforward reading of the model: effect times t_k + Td(direction); the target at t
    is the change with the largest effect time <= t (later command on ties); exact first order
    between consecutive effect times."""
    effects, last = [], i0
    for k, (t, v) in enumerate(changes):
        if v != last:
            effects.append((t + (lag.dead_time_rise if v > last else lag.dead_time_fall), k, v))
            last = v
    cuts = sorted({0.0, t_end, *(e for e, _, _ in effects if 0.0 < e < t_end)})
    i = i0

    def target(tau):
        best = (-math.inf, -1, i0)
        for item in effects:
            if item[0] <= tau and item[:2] >= best[:2]:
                best = item
        return best[2]

    for ta, tb in itertools.pairwise(cuts):
        e = target(0.5 * (ta + tb))
        tau = lag.time_constant_rise if e > i else lag.time_constant_fall
        i = e if tau <= 0 or e == i else e + (i - e) * math.exp(-(tb - ta) / tau)
    return i


@settings(max_examples=200, deadline=None)
@given(
    td=st.tuples(*(st.floats(0.0, 0.03) for _ in range(4))),
    steps=st.lists(st.tuples(st.integers(1, 6), st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.0])), min_size=1, max_size=25),
)
def test_matches_reference_for_random_command_sequences(td, steps):
    lag = LagParams(td[0], td[1], td[2], td[3])
    coil = CoilLag(lag)
    changes, t = [], 0.0
    for gap, value in steps:
        coil.command(t, value)
        changes.append((t, value))
        for _ in range(gap):
            t += 0.002
            coil.advance(t)
    assert coil.i == pytest.approx(_reference(lag, 0.0, changes, t), abs=1e-9)
