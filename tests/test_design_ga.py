"""GA operators of section 4.3.4 and the GA + LQG study of 4.3 (small populations here)."""
from __future__ import annotations

import importlib.util
import itertools
import math
import multiprocessing as mp
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from controllers.design import ga, ga_lqg


def test_coding_roundtrip_and_formula():
    coding = ga.BinaryCoding((ga.Gene("a", 8000.0, 18000.0, 10), ga.Gene("b", 30.0, 40.0, 4)))
    assert coding.n_bits == 14
    zeros = np.zeros(14, bool)
    ones = np.ones(14, bool)
    np.testing.assert_allclose(coding.decode(zeros), [8000.0, 30.0])
    np.testing.assert_allclose(coding.decode(ones), [18000.0, 40.0])
    # x = lo + M (hi - lo) / (2^k - 1): M = 0b1000000000 = 512
    c = zeros.copy()
    c[0] = True
    assert coding.decode(c)[0] == pytest.approx(8000.0 + 512 * 10000.0 / 1023)
    x = coding.decode(coding.encode([12345.0, 33.3]))
    assert abs(x[0] - 12345.0) <= 10000.0 / 1023 / 2 + 1e-9
    assert abs(x[1] - 33.3) <= 10.0 / 15 / 2 + 1e-9


def test_roulette_probabilities_proportional_to_fitness():
    rng = np.random.default_rng(0)
    f = np.array([1.0, 2.0, 3.0, 4.0, 0.0])
    n = 200_000
    counts = np.bincount(ga.roulette_select(f, n, rng), minlength=f.size) / n
    expected = f / f.sum()
    # binomial standard error ~ 0.001; 5 sigma
    np.testing.assert_allclose(counts, expected, atol=0.005)
    assert counts[-1] == 0.0
    with pytest.raises(ValueError):
        ga.roulette_select(np.array([1.0, -1.0]), 3, rng)


def test_three_point_crossover_preserves_genes():
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = rng.random(30) < 0.5
        b = ~a                      # every bit differs, so swaps are visible
        c, d = ga.three_point_crossover(a, b, rng)
        # bit by bit, the children hold the parents' pair of genes
        assert np.all((c == a) & (d == b) | (c == b) & (d == a))
        swapped = c != a
        # 3 cut points -> segments alternate: at most 4 segments, 3 or fewer switches
        switches = int(np.sum(swapped[1:] != swapped[:-1]))
        assert 1 <= switches <= 3
        assert not swapped[0]       # the first segment stays with its parent


def test_crossover_rate():
    rng = np.random.default_rng(2)
    pop = np.zeros((1000, 20), bool)
    pop[1::2] = True
    crossed = 0
    trials = 20
    for _ in range(trials):
        out = ga.crossover_population(pop, 0.6, rng)
        crossed += int(np.sum(np.any(out != pop, axis=1)))
    # each pair crosses with p = 0.6 only when the two mates differ (p ~ 1/2 here)
    rate = crossed / (trials * 1000)
    assert rate == pytest.approx(0.6 * 0.5, abs=0.03)


def test_mutation_rate_and_single_bit():
    rng = np.random.default_rng(3)
    pop = rng.random((20_000, 16)) < 0.5
    out, hit = ga.mutate(pop, 0.1, rng)
    flips = np.sum(out != pop, axis=1)
    assert hit.mean() == pytest.approx(0.1, abs=0.01)
    assert np.all(flips[hit] == 1)
    assert np.all(flips[~hit] == 0)


def test_stagnation_rule_raises_pm_then_stops():
    rule = ga.StagnationRule(pm=0.1, patience=15, boost=0.10, extra=5)
    assert not rule.update(1.0)
    for _ in range(14):
        assert not rule.update(1.0)
        assert rule.pm == pytest.approx(0.1)
    assert not rule.update(1.0)          # 15th unchanged generation: raise Pm by 10 %
    assert rule.pm == pytest.approx(0.11)
    for _ in range(4):
        assert not rule.update(1.0)
    assert rule.update(1.0)              # 5 more unchanged generations: converged


def test_stagnation_rule_resets_on_improvement():
    rule = ga.StagnationRule(pm=0.1)
    rule.update(1.0)
    for _ in range(16):
        rule.update(1.0)
    assert rule.pm == pytest.approx(0.11)
    assert not rule.update(1.5)
    for _ in range(14):
        assert not rule.update(1.5)
    assert rule.pm == pytest.approx(0.11)


def sphere_fitness(x, context):
    """Top-level test fitness: maximum 1 at x = context."""
    return 1.0 / (1.0 + float(np.sum((np.asarray(x) - np.asarray(context)) ** 2))), None


CODING = ga.BinaryCoding((ga.Gene("x", -5.0, 5.0, 12), ga.Gene("y", -5.0, 5.0, 12)))


def test_run_ga_finds_optimum_and_is_reproducible():
    cfg = ga.GAConfig(population=40, max_generations=60)
    r1 = ga.run_ga(sphere_fitness, CODING, cfg, context=(1.0, -2.0), rng=5)
    r2 = ga.run_ga(sphere_fitness, CODING, cfg, context=(1.0, -2.0), rng=5)
    assert np.allclose(r1.best_x, [1.0, -2.0], atol=0.3)
    np.testing.assert_array_equal(r1.best_x, r2.best_x)
    best = [h["f_max"] for h in r1.history]
    assert all(b2 >= b1 - 1e-12 for b1, b2 in itertools.pairwise(best))   # elitism: monotone
    assert r1.stop_reason in {"delta_f", "stagnation", "max_generations"}


def test_executor_gives_same_result_as_serial():
    cfg = ga.GAConfig(population=20, max_generations=10)
    serial = ga.run_ga(sphere_fitness, CODING, cfg, context=(0.0, 0.0), rng=7)
    with ThreadPoolExecutor(2) as pool:
        threaded = ga.run_ga(sphere_fitness, CODING, cfg, context=(0.0, 0.0), rng=7, executor=pool)
    np.testing.assert_array_equal(serial.best_x, threaded.best_x)
    assert serial.history == threaded.history


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed not installed")
def test_dask_client_plugs_in():
    from distributed import Client, LocalCluster

    cfg = ga.GAConfig(population=16, max_generations=4)
    serial = ga.run_ga(sphere_fitness, CODING, cfg, context=(0.0, 0.0), rng=9)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False) as cluster, Client(cluster) as client:
        distributed = ga.run_ga(sphere_fitness, CODING, cfg, context=(0.0, 0.0), rng=9, executor=client)
    np.testing.assert_array_equal(serial.best_x, distributed.best_x)


# ---- GA + LQG study -------------------------------------------------------------------

SETUP = ga_lqg.GALQGSetup().with_reference()


def test_passive_rms_matches_analytic_variance():
    """Body-travel-free check: for the passive car the Lyapunov RMS equals the integral of
    |H(j w)|^2 W / (2 pi) computed on a frequency grid."""
    s = SETUP.base
    m = ga_lqg.quarter_car_418(s)
    W = SETUP.road_intensity()
    rms = ga_lqg.rms_passive(s, W)
    w = np.linspace(1e-3, 2000.0, 400_001)
    A, G, Cz = m["A"], m["G"], m["Cz"]
    H = np.array([Cz @ np.linalg.solve(1j * wi * np.eye(4) - A, G) for wi in w[::100]])[:, :, 0]
    var = np.trapezoid(np.abs(H) ** 2, w[::100], axis=0) * W / np.pi   # two-sided integral
    np.testing.assert_allclose(rms, np.sqrt(var), rtol=2e-2)


def test_lqg_beats_passive_on_the_index():
    r = ga_lqg.rms_lqg(SETUP.base, SETUP)
    J = ga_lqg.index_j(r, SETUP)
    assert 0.5 < J < 1.0          # passive initial structure has J = 1 by construction
    passive = dict(zip(ga_lqg.OUTPUTS, ga_lqg.rms_passive(SETUP.base, SETUP.road_intensity())))
    assert ga_lqg.index_j(passive, SETUP) == pytest.approx(1.0)
    assert r["body_accel"] < passive["body_accel"]


def test_rms_scales_with_sqrt_speed():
    """White road velocity intensity is proportional to u (eq. 4.11): passive RMS ~ sqrt(u);
    the LQG (Kalman gain redesigned per speed, fixed sensor noise) stays close to it."""
    p20 = ga_lqg.rms_passive(SETUP.base, SETUP.road_intensity(20.0))
    p30 = ga_lqg.rms_passive(SETUP.base, SETUP.road_intensity(30.0))
    np.testing.assert_allclose(p30 / p20, math.sqrt(1.5), rtol=1e-9)
    r20 = ga_lqg.rms_lqg(SETUP.base, SETUP, 20.0)
    r30 = ga_lqg.rms_lqg(SETUP.base, SETUP, 30.0)
    for k in ga_lqg.OUTPUTS:
        assert r30[k] / r20[k] == pytest.approx(math.sqrt(1.5), rel=0.02)


def test_ga_lqg_small_run_lowers_kt_and_improves_j():
    cfg = ga.GAConfig(population=24, max_generations=12)
    result, setup = ga_lqg.run_ga_lqg(config=cfg, rng=3)
    ks, kt, _ = result.best_x
    assert kt < SETUP.base.kt                     # the chapter's direction: softer tyre
    t = ga_lqg.tables(result, setup)
    assert t["J_after"] < t["J_before"]
    assert t["table_4_3"]["20"]["method1"]["tyre_load"] < t["table_4_3"]["20"]["method2"]["tyre_load"]
    assert result.history[-1]["f_max"] == pytest.approx(1.0 / t["J_after"])
    assert t["directions"]["kt"]["ours"] == "down"
    assert t["directions"]["ks"]["ours"] == ("up" if ks > SETUP.base.ks else "down")
    sens = t["sensitivity"]
    assert sens["kt"]["change"] > 0.3 and abs(sens["ks"]["change"]) < 0.01   # measured 64 % and 0.08 %
    semi = t["table_4_3"]["20"]
    # the semi-active realisation keeps the softer tyre's advantage (the GA's kt is well below
    # 120000, a tyre-load gap of > 10 %, against ~5 % statistical error of a 100 s run)
    assert semi["method1_semi_active"]["tyre_load"] < semi["method2_semi_active"]["tyre_load"]


# ---- why ks goes down (README "Design studies", scripts/study_ga_lqg_directions.py) --------


@pytest.mark.parametrize("ks,kt,m1,cs", [(8000.0, 120000.0, 34.0, 1000.0), (18000.0, 80000.0, 30.0, 1000.0),
                                         (14000.0, 180000.0, 40.0, 300.0)])
def test_passive_travel_does_not_depend_on_ks_or_kt(ks, kt, m1, cs):
    """White road velocity of intensity W: var(x2 - x1) = W (m1 + m2) / (2 cs) exactly, for any
    ks and kt. So a stiffer spring does not reduce the passive car's travel."""
    s = ga_lqg.Structure(ks=ks, kt=kt, m1=m1, cs=cs)
    W = SETUP.road_intensity()
    travel = ga_lqg.rms_passive(s, W)[2]
    assert travel**2 == pytest.approx(W * (s.m1 + s.m2) / (2.0 * s.cs), rel=1e-9)


def test_passive_body_accel_rises_with_ks():
    W = SETUP.road_intensity()
    acc = [ga_lqg.rms_passive(ga_lqg.Structure(ks=ks), W)[0] for ks in (8000.0, 11000.0, 14000.0, 18000.0)]
    assert all(b > a for a, b in itertools.pairwise(acc))
    assert acc[-1] / acc[0] > 1.2           # 0.89 -> 1.13 m/s^2


def test_active_lqg_realises_its_own_spring_so_j_is_flat_in_ks():
    """An ideal force can add or cancel any spring force: the LQG realises about the same
    effective spring ks + Kc[x2-x1] for every ks, and J hardly moves; the passive car's J
    changes by > 10 % over the same range."""
    lo, hi = ga_lqg.Structure(ks=8000.0), ga_lqg.Structure(ks=18000.0)
    k_lo, k_hi = ga_lqg.effective_stiffness(lo, SETUP), ga_lqg.effective_stiffness(hi, SETUP)
    assert abs(k_hi - k_lo) < 0.05 * (hi.ks - lo.ks)        # measured 2 %: 9226 vs 9424 N/m
    J_lo = ga_lqg.index_j(ga_lqg.rms_lqg(lo, SETUP), SETUP)
    J_hi = ga_lqg.index_j(ga_lqg.rms_lqg(hi, SETUP), SETUP)
    assert abs(J_hi - J_lo) < 5e-3 * J_lo                   # measured 0.05 %
    W = SETUP.road_intensity()
    pas = [ga_lqg.index_j(dict(zip(ga_lqg.OUTPUTS, ga_lqg.rms_passive(s, W))), SETUP) for s in (lo, hi)]
    assert pas[1] - pas[0] > 0.1 * pas[0]


def test_simulated_active_lqg_matches_covariance():
    """`simulate_lqg` without the clip reproduces the Lyapunov RMS. Tolerance: 195 s of a body
    mode with ~0.5 s correlation time is ~400 independent samples, so the RMS has ~3.5 %
    standard error; plus ~1 % from the 2 ms ZOH discretisation -> 12 % is ~3 sigma."""
    s = SETUP.base
    sim = ga_lqg.simulate_lqg([s], SETUP, semi_active=False, duration=200.0, seed=2)[0]
    cov = ga_lqg.rms_lqg(s, SETUP)
    for k in ("body_accel", "tyre_load", "travel", "force"):
        assert sim[k] == pytest.approx(cov[k], rel=0.12), k
    assert sim["power_max"] > 0.0       # the ideal LQG force does put energy in at times


def test_semi_active_force_only_dissipates_and_the_softer_spring_wins():
    """Semi-active realisation: U (x2' - x1') <= 0 at every step and |U| <= umax. A damper
    cannot make the softening spring force the LQG wants, so the softer spring does better:
    J 0.887 at ks 8000 against 0.936 at 18000 (same road samples, so the ~5 % gap is far
    above the run-to-run noise of the difference)."""
    structs = [ga_lqg.Structure(ks=8000.0), ga_lqg.Structure(ks=18000.0)]
    r = ga_lqg.simulate_lqg(structs, SETUP, semi_active=True, duration=60.0, seed=3)
    assert all(x["power_max"] <= 0.0 for x in r)
    assert ga_lqg.index_j(r[0], SETUP) < ga_lqg.index_j(r[1], SETUP)
    capped = ga_lqg.simulate_lqg(structs[:1], SETUP, semi_active=True, umax=20.0, duration=20.0, seed=3)[0]
    assert capped["force"] <= 20.0 and capped["power_max"] <= 0.0


def test_own_passive_normalisation_raises_ks_only_by_rewarding_a_worse_passive_car():
    """Reading C of the directions study: J_i / RMS_i of the *same* structure's passive car
    prefers ks 18000 over 14000 (the chapter's direction), yet the LQG car it picks has higher
    body acceleration and a higher J by the initial-car normalisation: the ratio improves
    because the stiffer passive reference gets worse, not because the design does."""
    W = SETUP.road_intensity()
    mid, stiff = ga_lqg.Structure(ks=14000.0, kt=80000.0), ga_lqg.Structure(ks=18000.0, kt=80000.0)
    r_mid, r_stiff = ga_lqg.rms_lqg(mid, SETUP), ga_lqg.rms_lqg(stiff, SETUP)

    def own(r, s):
        ref = ga_lqg.rms_passive(s, W)
        return float(np.sqrt(np.sum(np.array(SETUP.weights) * (np.array([r[k] for k in ga_lqg.OUTPUTS]) / ref) ** 2)))

    assert own(r_stiff, stiff) < own(r_mid, mid) - 0.02          # 0.757 vs 0.811
    assert r_stiff["body_accel"] > r_mid["body_accel"]
    assert ga_lqg.index_j(r_stiff, SETUP) > ga_lqg.index_j(r_mid, SETUP)


def test_chapter_structure_change_gives_far_less_than_table_4_3():
    """The chapter's own Table 4.2 structures (before 14000/120000/34, after 15200/100670/32)
    with one LQG design method, ideal force, 20 m/s: softer tyres lower the tyre load and
    the body acceleration by some 10-20 %, travel hardly moves. The chapter's Table 4.3 claims
    -47 % and -51 %: more than twice what the structure change can give (README)."""
    before = ga_lqg.rms_lqg(ga_lqg.Structure(), SETUP)
    after = ga_lqg.rms_lqg(ga_lqg.Structure(ks=15200.0, kt=100670.0, m1=32.0), SETUP)
    change = {k: after[k] / before[k] - 1.0 for k in ("body_accel", "tyre_load", "travel")}
    assert -0.25 < change["body_accel"] < 0.0 and -0.25 < change["tyre_load"] < 0.0
    assert abs(change["travel"]) < 0.05
    printed = {"body_accel": 0.8987 / 1.7045 - 1.0, "tyre_load": 168.1779 / 344.0955 - 1.0}
    for k, v in printed.items():
        assert v < 2.0 * change[k], k  # the chapter's gain is more than twice ours


# ---- what sets ks's direction (study section 5) ----------------------------------------------


@pytest.mark.parametrize("cs", [100.0, 1000.0])
def test_ks_is_redundant_with_a_perfect_sensor_and_free_control(cs):
    """The force acts in parallel with the spring: with accel noise 1e-8 and rho 1e-9 the LQG
    cancels any ks, and J is the same over ks's whole range to 1e-4 (measured 1e-5). kt is in
    series with the tyre, where no suspension force acts, and m1 is inertia: both still move J
    (measured 62-69 % and 5-6 %)."""
    setup = ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=cs), accel_noise=1e-8, rho=1e-9).with_reference()
    sens = ga_lqg.sensitivity(ga_lqg.Structure(cs=cs, kt=80000.0, m1=30.0), setup)
    assert abs(sens["ks"]["change"]) < 1e-4
    assert sens["kt"]["change"] > 0.3
    assert sens["m1"]["change"] > 0.02


def _best_x_cs_seed(task: tuple[float, int]) -> tuple[float, float, float]:
    cs, seed = task
    cfg = ga.GAConfig(population=40, max_generations=30)
    ks, kt, m1 = ga_lqg.run_ga_lqg(ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=cs)), cfg, rng=seed)[0].best_x
    return float(ks), float(kt), float(m1)


def test_the_unprinted_cs_sets_the_sign_of_ks():
    """Default LQG (noise 1e-4, rho 1e-7): with cs = 100 N s/m J falls with ks (measured
    -1.0 % over the range), with cs = 1000 it rises (+0.09 %). The GA follows: four seeds at
    cs 100 all end above the initial ks 14000 with kt near its lower bound (the chapter's
    directions), while at cs 1000 most end below it."""
    def change(cs):
        setup = ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=cs)).with_reference()
        return ga_lqg.sensitivity(ga_lqg.Structure(cs=cs, kt=80000.0, m1=30.0), setup)["ks"]["change"]

    assert change(100.0) < -0.005
    assert 0.0 < change(1000.0) < 0.005
    # the eight GA runs are independent (each its own seed): two processes at once on 2 cores
    tasks = [(cs, seed) for cs in (100.0, 1000.0) for seed in range(4)]
    with mp.get_context("fork").Pool(2) as pool:
        best = dict(zip(tasks, pool.map(_best_x_cs_seed, tasks)))
    ends = {cs: [best[(cs, seed)] for seed in range(4)] for cs in (100.0, 1000.0)}
    assert all(ks > 14000.0 and kt < 100000.0 for ks, kt, _ in ends[100.0])   # measured 14840-17858
    assert sum(ks < 14000.0 for ks, _, _ in ends[1000.0]) >= 3                 # measured 8078-11050


@pytest.mark.parametrize("cs", [100.0, 1000.0])
def test_costlier_control_makes_the_softer_spring_win_at_any_cs(cs):
    """rho 1e-5 (LQG force RMS ~80 N instead of ~180-200 N): cancelling the spring now costs,
    so J rises with ks at cs 100 as well (measured +23 % at cs 100, +6.9 % at cs 1000), and
    the LQG leaves more of ks in place (effective spring 8.5 -> 15.0 kN/m at cs 1000)."""
    setup = ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=cs), rho=1e-5).with_reference()
    at = ga_lqg.Structure(cs=cs, kt=80000.0, m1=30.0)
    assert ga_lqg.sensitivity(at, setup)["ks"]["change"] > 0.03
    k_lo = ga_lqg.effective_stiffness(replace(at, ks=8000.0), setup)
    k_hi = ga_lqg.effective_stiffness(replace(at, ks=18000.0), setup)
    assert k_hi - k_lo > 0.4 * (18000.0 - 8000.0)


def test_settings_near_the_chapters_method_2_make_ks_fall_hardest():
    """Light damping and weak control (cs 80, rho 1e-3) bring the LQG car on the initial
    structure near the chapter's method 2 in acceleration and travel (measured 1.78 m/s^2 and
    0.038 m against 1.70 and 0.046; its tyre load, 1613 N against 344, is not), and there the
    softer spring wins by far (measured +59 % J over ks's range). So no single setting gives
    both the chapter's Table 4.3 magnitudes and its ks direction."""
    setup = ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=80.0), rho=1e-3).with_reference()
    r = ga_lqg.rms_lqg(setup.base, setup)
    assert r["body_accel"] == pytest.approx(1.7045, rel=0.1)
    assert r["travel"] == pytest.approx(0.0459, rel=0.25)
    assert r["tyre_load"] > 3.0 * 344.0955
    sens = ga_lqg.sensitivity(ga_lqg.Structure(cs=80.0, kt=80000.0, m1=30.0), setup)
    assert sens["ks"]["change"] > 0.3
