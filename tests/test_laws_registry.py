"""Control laws: registry load tests, bad parameters, determinism, semi-active clipping and
the SMC ring buffer (eq. 4.35-4.38)."""
import math

import numpy as np
import pytest

from controllers.laws import LAWS, Measurement, make_law
from controllers.models import quarter_car
from controllers.params import AUTOMOTIVE_DAMPER, damper_preset
from controllers.smc_design import CHAPTER_G, chapter_gains, design_smc, surface_terms

X = (0.001, 0.01, 0.05, 0.2)
M = Measurement(0.3, 0.01, 0.002, 50.0)

BAD = {
    "passive": {"current_a": 5.0},
    "skyhook_onoff": {"i_on": -1.0},
    "skyhook": {"c_sky": -3.0},
    "smc": {"beta": -1.0},
    "controller_i": {"tau": -0.01},
    "controller_ii": {"tau": 0.028},
    "lqg": {"r": 0.0},
}


@pytest.mark.parametrize("name", sorted(LAWS))
def test_load_by_name_gives_that_law(name):
    law = make_law(name)
    assert law.name == name
    u, i = law.step(M, X)
    d = law.damper
    assert d.i_min <= i <= d.i_max
    assert math.isfinite(u)


def test_unknown_name_lists_known_names():
    with pytest.raises(ValueError) as exc:
        make_law("groundhook")
    msg = str(exc.value)
    assert "\n" not in msg
    for name in LAWS:
        assert name in msg


@pytest.mark.parametrize("name", sorted(LAWS))
def test_bad_parameter_is_one_line_value_error(name):
    with pytest.raises(ValueError) as exc:
        make_law(name, **BAD[name])
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("name", sorted(LAWS))
def test_unknown_option_and_bad_common_options(name):
    with pytest.raises(ValueError):
        make_law(name, no_such_option=1)
    with pytest.raises(ValueError):
        make_law(name, actuator="hydraulic")
    with pytest.raises(ValueError):
        make_law(name, damper="no_such_damper")


@pytest.mark.parametrize("name", sorted(LAWS))
def test_replay_is_bit_for_bit(name):
    rng = np.random.default_rng(5)
    xs = [tuple(float(v) for v in row) for row in rng.normal(0, [0.01, 0.01, 0.1, 0.3], (300, 4))]
    ms = [Measurement(*map(float, row)) for row in rng.normal(0, [1, 0.01, 0.01, 100], (300, 4))]
    runs = []
    for _ in range(2):
        law = make_law(name)
        law.reset()
        runs.append([law.step(m, x) for m, x in zip(ms, xs)])
    assert runs[0] == runs[1]
    law.reset()  # reset gives the same sequence again
    assert [law.step(m, x) for m, x in zip(ms, xs)] == runs[0]


def test_nan_estimate_raises():
    law = make_law("controller_i")
    with pytest.raises(ValueError):
        law.update(M, (math.nan, 0.0, 0.0, 0.1))


def test_semi_active_clip_never_pushes_against_motion():
    law = make_law("skyhook", c_sky=5000.0)
    d = damper_preset("automotive")
    f_min, f_max = d.coulomb_force(d.i_min), d.coulomb_force(d.i_max)
    rng = np.random.default_rng(0)
    for x2d, v in rng.normal(0, [0.5, 0.5], (500, 2)):
        u = law.update(M, (0.0, 0.0, float(x2d), float(v)))
        if abs(v) > 1e-3:
            assert u * v > 0 and f_min - 1e-9 <= abs(u) <= f_max + 1e-9
        # against the motion -> minimum current
        if x2d * v < 0 and abs(v) > 1e-3:
            assert law.current(u, v) == d.i_min
    ideal = make_law("skyhook", c_sky=5000.0, actuator="ideal")
    assert ideal.update(M, (0.0, 0.0, 1.0, -1.0)) == pytest.approx(5000.0 + AUTOMOTIVE_DAMPER.cs)


def test_passive_constant_current():
    law = make_law("passive", current_a=0.5)
    for v in (-1.0, -0.01, 0.0, 0.2):
        assert law.step(M, (0.0, 0.0, 0.3, v))[1] == 0.5


def test_onoff_skyhook_switches_on_sign_of_product():
    law = make_law("skyhook_onoff")
    assert law.step(M, (0, 0, 0.2, 0.1))[1] == pytest.approx(2.0)
    assert law.step(M, (0, 0, -0.2, 0.1))[1] == 0.0


def test_ring_buffer_records_the_clipped_force_over_tau():
    law = make_law("controller_i", tau=0.01, dt=0.002)  # 5 samples
    assert law.describe()["ring_samples"] == 5
    cmds = []
    for k in range(12):
        x = (0.0, 0.0, 0.1 * (-1) ** k, 0.2 * (-1) ** (k // 2))
        cmds.append(law.update(M, x))
    assert law._sum == pytest.approx(sum(cmds[-5:]))
    assert sorted(law._ring) == sorted(cmds[-5:])
    law.reset()
    assert law._sum == 0.0 and law.last_s == 0.0


def test_controller_ii_has_no_ring_and_same_designed_k():
    i, ii = make_law("controller_i"), make_law("controller_ii")
    assert ii.describe()["ring_samples"] == 0
    assert i.describe()["ring_samples"] == 14
    assert i.gains.K == ii.gains.K  # the skyhook reference is LMI-certified at 1.25 * 28 ms


def test_chapter_preset_and_designed_surface():
    printed = chapter_gains()
    assert printed.G == CHAPTER_G and printed.beta == 34.0 and printed.alpha == 0.15
    t = surface_terms(printed, None, 1317.0)
    assert t["GB"] == pytest.approx(1.0, abs=0.01)
    assert t["GE"] / t["GB"] == pytest.approx(160e3, rel=0.01)
    g = design_smc(tau=0.028)
    t = surface_terms(g, None, 400.0)
    assert t["GB"] == pytest.approx(1.0) and t["GE"] == 0.0
    law = make_law("controller_i", gains="chapter", damper="chapter")
    assert law.describe()["GE"] / law.describe()["GB"] == pytest.approx(160e3, rel=0.02)


def test_deprecated_preset_name_seed_still_works_with_one_warning(capsys, monkeypatch):
    """The chapter's presets were once named 'seed' (a name now kept for the RNG seed): for
    one release the old name still gives the chapter's damper and gains, with one line on
    stderr per process."""
    from controllers import params

    monkeypatch.setattr(params, "_warned", set())
    old = make_law("controller_i", gains="seed", damper="seed")
    new = make_law("controller_i", gains="chapter", damper="chapter")
    assert old.describe() == new.describe()
    assert params.damper_preset("seed") == params.CHAPTER_DAMPER
    err = capsys.readouterr().err.splitlines()
    assert err == ["warning: preset name 'seed' is deprecated, use 'chapter'"]
    with pytest.raises(ValueError, match="'designed', 'chapter' or SMCGains"):
        make_law("controller_i", gains="seeds")


def test_smc_ideal_actuator_keeps_s_at_zero_on_the_lagged_plant():
    """With the ring buffer and an ideal actuator, s' = -beta s whatever the lag (eq. 4.35-4.37):
    starting from s = 0, s stays at the discretisation level while x moves."""
    dt, tau = 0.002, 0.028
    m = quarter_car(cs=AUTOMOTIVE_DAMPER.cs)
    import scipy.linalg

    n = 4
    Mx = np.zeros((6, 6))
    Mx[:4, :4], Mx[:4, 4], Mx[:4, 5] = m.A, m.B[:, 0], m.E[:, 0]
    Md = scipy.linalg.expm(Mx * dt)
    F, Gu, Gw = Md[:n, :n], Md[:n, 4], Md[:n, 5]
    law = make_law("controller_i", actuator="ideal", tau=tau, dt=dt, predictor="integral")
    law.reset()
    x = np.zeros(4)
    pending = [0.0] * 14
    s_max, x_max = 0.0, 0.0
    for k in range(1000):
        w = 0.01 * math.sin(2 * math.pi * 1.3 * k * dt)
        u = law.update(Measurement(0.0, x[1], w, 0.0), tuple(x))
        pending.append(u)
        x = F @ x + Gu * pending.pop(0) + Gw * w
        s_max = max(s_max, abs(law.last_s))
        x_max = max(x_max, abs(x[2]))
    assert x_max > 0.01
    # |G x| is ~ m2 * |x2'| ~ 3 N s here; s stays orders of magnitude smaller
    assert s_max < 0.02 * 320 * x_max


def test_zeta_sets_the_skyhook_reference_gain():
    import math

    k = make_law("controller_i", zeta=0.8).gains.K
    assert k[:2] == (0.0, 0.0) and k[3] == 0.0
    assert k[2] == pytest.approx(2 * 0.8 * math.sqrt(20_000.0 * 320.0))
    with pytest.raises(ValueError):
        make_law("controller_ii", zeta=0.0)


def test_exact_predictor_sees_tau_ahead_on_the_nominal_model():
    """Ideal actuator, pure dead time of n samples = the law's tau, road held: the predicted
    relative velocity the law clips with equals the true one n samples later."""
    import scipy.linalg

    dt, n = 0.002, 14
    m = quarter_car(cs=AUTOMOTIVE_DAMPER.cs)
    Mx = np.zeros((6, 6))
    Mx[:4, :4], Mx[:4, 4], Mx[:4, 5] = m.A, m.B[:, 0], m.E[:, 0]
    Md = scipy.linalg.expm(Mx * dt)
    F, Gu, Gw = Md[:4, :4], Md[:4, 4], Md[:4, 5]
    law = make_law("controller_i", actuator="ideal", tau=n * dt, dt=dt)
    law.reset()
    x = np.array([0.01, 0.005, 0.1, -0.2])
    pending = [0.0] * n
    predicted, actual = [], []
    w = 0.004
    for _ in range(300):
        law.update(Measurement(0.0, x[1], w, 0.0), tuple(x))
        predicted.append(law._clip_velocity(tuple(x)))
        actual.append(x[3])
        pending.append(law.last_u)
        x = F @ x + Gu * pending.pop(0) + Gw * w
    err = np.abs(np.array(predicted[:-n]) - np.array(actual[n:]))
    assert np.max(np.abs(actual)) > 0.05
    assert err.max() < 1e-9
