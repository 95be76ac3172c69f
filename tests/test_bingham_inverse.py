"""Bingham model (eq. 4.32) and its semi-active inverse: round trips, monotonicity, edges."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.bingham import (
    DEAD_BAND,
    BinghamInverse,
    controllable_force,
    current_for_damper_force,
    current_for_force,
    force,
)
from controllers.params import DAMPER_PRESETS, BinghamParams

PRESETS = list(DAMPER_PRESETS.values())
LINEAR = BinghamParams(cs=500.0, a1=0.0, a2=1000.0, a3=100.0, i_min=0.0, i_max=2.0)
CONCAVE = BinghamParams(cs=500.0, a1=-100.0, a2=1000.0, a3=100.0, i_min=0.2, i_max=3.0)
CONVEX_NEG_A2 = BinghamParams(cs=0.0, a1=500.0, a2=-200.0, a3=300.0, i_min=0.5, i_max=2.5)
ALL = [*PRESETS, LINEAR, CONCAVE, CONVEX_NEG_A2]

params_st = st.sampled_from(ALL)
speed_st = st.floats(min_value=2 * DEAD_BAND, max_value=2.0)
sign_st = st.sampled_from([1.0, -1.0])
frac_st = st.floats(min_value=0.0, max_value=1.0)


def test_force_matches_eq_4_32_by_hand():
    p = DAMPER_PRESETS["chapter"]
    # 1 A at 0.1 m/s: 1317*0.1 + 18.98 + 51.22 + 314.77
    assert force(1.0, 0.1, p) == pytest.approx(131.7 + 384.97)
    assert force(1.0, -0.1, p) == pytest.approx(-131.7 - 384.97)
    assert force(2.0, 0.0, p) == 0.0


@settings(max_examples=300, deadline=None)
@given(params_st, speed_st, sign_st, frac_st)
def test_round_trip_when_achievable(p, speed, sign, frac):
    v = sign * speed
    f_lo, f_hi = p.coulomb_force(p.i_min), p.coulomb_force(p.i_max)
    u = sign * (f_lo + frac * (f_hi - f_lo))
    current = current_for_force(u, v, p)
    assert force(current, v, p) == pytest.approx(p.cs * v + u, rel=1e-9, abs=1e-6)
    assert BinghamInverse(p)(u, v) == pytest.approx(current, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(params_st, st.floats(-5.0, 5.0), st.floats(-1e5, 1e5))
def test_always_in_range(p, v, u):
    current = current_for_force(u, v, p)
    assert p.i_min <= current <= p.i_max


@settings(max_examples=200, deadline=None)
@given(params_st, speed_st, sign_st, st.floats(0.0, 2e4), st.floats(0.0, 2e4))
def test_monotone_in_magnitude_along_motion(p, speed, sign, m1, m2):
    v = sign * speed
    lo, hi = sorted((m1, m2))
    assert current_for_force(sign * lo, v, p) <= current_for_force(sign * hi, v, p)


@settings(max_examples=200, deadline=None)
@given(params_st, speed_st, sign_st, st.floats(1e-6, 1e5))
def test_force_against_motion_gets_minimum(p, speed, sign, magnitude):
    assert current_for_force(-sign * magnitude, sign * speed, p) == p.i_min


@pytest.mark.parametrize("p", ALL)
def test_edges(p):
    f_lo, f_hi = p.coulomb_force(p.i_min), p.coulomb_force(p.i_max)
    # below the a3 residual -> minimum; above the maximum -> maximum
    assert current_for_force(0.5 * f_lo, 0.2, p) == p.i_min
    assert current_for_force(f_hi * 1.5 + 1.0, 0.2, p) == p.i_max
    assert current_for_force(-(f_hi * 1.5 + 1.0), -0.2, p) == p.i_max
    assert current_for_force(math.inf, 0.2, p) == p.i_max
    assert current_for_force(0.0, 0.2, p) == p.i_min
    # velocity inside the dead band -> minimum, whatever is asked
    for v in (0.0, 0.5 * DEAD_BAND, -0.5 * DEAD_BAND):
        assert current_for_force(f_hi, v, p) == p.i_min
    # just outside the dead band the inverse acts
    assert current_for_force(f_hi, 1.01 * DEAD_BAND, p) == p.i_max
    # a zero dead band acts at any nonzero speed
    assert current_for_force(f_hi, 1e-9, p, dead_band=0.0) == p.i_max


@pytest.mark.parametrize("args", [(math.nan, 0.1), (100.0, math.nan), (math.nan, math.nan)])
def test_nan_in_raises(args):
    p = DAMPER_PRESETS["automotive"]
    with pytest.raises(ValueError):
        current_for_force(*args, p)
    with pytest.raises(ValueError):
        BinghamInverse(p)(*args)
    with pytest.raises(ValueError):
        current_for_damper_force(*args, p)
    with pytest.raises(ValueError):
        force(*args, p)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(i_min=-0.5, i_max=2.0),  # negative range
        dict(i_min=2.0, i_max=1.0),  # inverted range
        dict(i_min=1.0, i_max=1.0),  # empty range
        dict(a1=-1000.0, i_max=2.0),  # F_MR decreasing before i_max
        dict(a3=-50.0),  # negative residual force
        dict(cs=-1.0),
        dict(a2=math.nan),
        dict(i_max=math.inf),
    ],
)
def test_bad_parameters_refused_at_construction(kwargs):
    base = dict(cs=400.0, a1=300.0, a2=840.0, a3=120.0, i_min=0.0, i_max=2.0)
    base.update(kwargs)
    with pytest.raises(ValueError):
        BinghamParams(**base)


def test_bad_dead_band_refused():
    with pytest.raises(ValueError):
        BinghamInverse(DAMPER_PRESETS["chapter"], dead_band=-1.0)


@settings(max_examples=200, deadline=None)
@given(params_st, speed_st, sign_st, frac_st)
def test_total_force_variant_round_trip(p, speed, sign, frac):
    v = sign * speed
    f_lo, f_hi = p.coulomb_force(p.i_min), p.coulomb_force(p.i_max)
    total = p.cs * v + sign * (f_lo + frac * (f_hi - f_lo))
    current = current_for_damper_force(total, v, p)
    assert force(current, v, p) == pytest.approx(total, rel=1e-9, abs=1e-6)


def test_achievable_is_what_the_damper_delivers():
    p = DAMPER_PRESETS["automotive"]
    inv = BinghamInverse(p)
    assert inv.achievable(-500.0, 0.3) == pytest.approx(p.a3)  # against motion: residual only
    assert inv.achievable(-1e6, -0.3) == pytest.approx(-p.coulomb_force(p.i_max))
    assert controllable_force(1.0, 0.3, p) == pytest.approx(p.coulomb_force(1.0))


@settings(max_examples=300, deadline=None)
@given(params_st, st.floats(-5.0, 5.0), st.floats(-1e5, 1e5))
def test_fast_inverse_agrees_with_reference_everywhere(p, v, u):
    assert BinghamInverse(p)(u, v) == current_for_force(u, v, p)


@settings(max_examples=200, deadline=None)
@given(params_st, st.floats(-5.0, 5.0), st.floats(-1e5, 1e5))
def test_delivered_force_never_adds_energy(p, v, u):
    """Whatever is asked, the damper's controllable force opposes the motion (u v >= 0)."""
    delivered = controllable_force(current_for_force(u, v, p), v, p)
    assert delivered * v >= 0.0
