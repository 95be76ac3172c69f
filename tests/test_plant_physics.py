"""Plant physics: exact linear part + implicit Bingham Coulomb force, against solve_ivp and
hand-derived properties (eq. 4.32, 4.33, 4.54-4.60)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers.params import BinghamParams, FullCarParams, QuarterCarParams
from rig.plant.models import make_model
from rig.plant.models.full import corner_geometry, static_tyre_loads
from rig.plant.params import GRAVITY
from rig.plant.settings import build_settings

DT = 0.002
# a fixed damper (the first automotive preset), so these checks do not move with the presets
DAMPER = BinghamParams(cs=400.0, a1=300.0, a2=840.0, a3=120.0)
DAMPER_CFG = {"cs": DAMPER.cs, "a1": DAMPER.a1, "a2": DAMPER.a2, "a3": DAMPER.a3}


def quarter_reference(sp, fmr, cs, band=1e-4, wn=2 * math.pi * 40, zeta=0.7, liftoff=True):
    """Eq. 4.33 + servo post written out directly, sgn(v) ~ tanh(v/band), setpoint held per
    sample, integrated by LSODA. Returns states [x2, x1, x2', x1', x0, x0'] at the samples."""
    q = QuarterCarParams()
    static = (q.m1 + q.m2) * GRAVITY
    n = len(sp)

    def rhs(t, y):
        x2, x1, v2, v1, x0, v0 = y
        s = sp[min(int(t / DT + 1e-9), n - 1)]
        v = v2 - v1
        fd = cs * v + fmr * math.tanh(v / band)
        ft = q.kt * (x0 - x1)
        if liftoff:
            ft = max(ft, -static)
        return [v2, v1, (-q.ks * (x2 - x1) - fd) / q.m2, (q.ks * (x2 - x1) + fd + ft) / q.m1, v0,
                wn * wn * (s - x0) - 2 * zeta * wn * v0]

    ts = np.arange(n + 1) * DT
    sol = solve_ivp(rhs, (0, ts[-1]), [0.0] * 6, method="LSODA", t_eval=ts, rtol=1e-8, atol=1e-10, max_step=DT / 2)
    assert sol.status == 0
    return sol.y


def run_quarter(sp, fmr, substeps=4):
    s = build_settings({"plant": {"substeps": substeps}, "damper": DAMPER_CFG})
    m = make_model(s)
    xs = [m.body_state()]
    for v in sp:
        m.step([v], [fmr], [fmr])
        xs.append(m.body_state())
    return np.array(xs).T


def _errors(got, ref):
    d_ref, d = ref[0] - ref[1], got[0] - got[1]
    return (np.max(abs(d - d_ref)) / np.max(abs(d_ref)),  # deflection
            np.max(abs(got[2] - ref[2])) / np.max(abs(ref[2])),  # body velocity
            np.max(abs(got[3] - ref[3])) / np.max(abs(ref[3])))  # wheel velocity


@pytest.mark.parametrize("freq,tol", [(2.0, 0.01), (9.0, 0.03)])
def test_quarter_matches_solve_ivp(freq, tol):
    """Sine of 20 mm on the post, cs 400 N s/m and F_MR 1260 N (1 A), 2 s. 2 Hz: stick-slip
    around the body mode (measured 0.15 % of peak at the default 4 substeps); 9 Hz: near the
    wheel hop, with tyre lift-off and stick-slip (measured 2.2 %; the error is first order in
    the substep at the contact and sign switches: 16 substeps bring it under 1 %)."""
    fmr = DAMPER.coulomb_force(1.0)
    sp = [0.02 * math.sin(2 * math.pi * freq * n * DT) for n in range(int(2.0 / DT))]
    ref = quarter_reference(sp, fmr, DAMPER.cs)
    assert max(_errors(run_quarter(sp, fmr), ref)) < tol
    if freq > 5:
        assert max(_errors(run_quarter(sp, fmr, substeps=16), ref)) < 0.01


def test_quarter_modes_body_and_wheel_hop():
    m = make_model(build_settings({"damper": {"cs": 0.0}}))
    f = sorted(set(np.round(np.abs(np.linalg.eigvals(m.mats.A)) / (2 * math.pi), 3)))
    assert f[0] == pytest.approx(1.21, abs=0.02)  # body mode, Table 4.5
    assert f[1] == pytest.approx(11.1, abs=0.2)  # wheel hop
    assert f[2] == pytest.approx(40.0, abs=0.01)  # servo post bandwidth


def test_damper_sticks_below_yield_force():
    """A slow post motion whose suspension force stays below F_MR cannot move the damper:
    the relative velocity is exactly 0 (no chatter), the car moves as one rigid body on the tyre."""
    s = build_settings({})
    m = make_model(s)
    fmr = 3000.0
    rel = []
    for n in range(1000):
        m.step([0.01 * math.sin(2 * math.pi * 0.5 * n * DT)], [fmr], [fmr])
        rel.append(m.car.relative_velocity()[0])
    assert max(abs(v) for v in rel[50:]) < 1e-9
    x = m.body_state()
    assert abs(x[0]) > 1e-3  # the body does move


def test_damper_dissipates_and_holds_spring_preload():
    """After a post step (post settled) the energy never grows (the damper only dissipates);
    once the damper sticks, the stuck damper holds the spring: |x2 - x1| <= F_MR / ks, and
    the car rocks on its (undamped) tyre as one body."""
    m = make_model(build_settings({}))
    q = QuarterCarParams()
    fmr = 500.0
    energy, rel = [], []
    for _ in range(3000):
        m.step([0.02], [fmr], [fmr])
        x2, x1, v2, v1, x0, _ = m.body_state()
        energy.append(0.5 * q.m2 * v2 ** 2 + 0.5 * q.m1 * v1 ** 2 + 0.5 * q.ks * (x2 - x1) ** 2
                      + 0.5 * q.kt * (x1 - x0) ** 2)
        rel.append(v2 - v1)
    e = np.array(energy[100:])
    # non-increasing up to the O(h^2) drift of the stuck constraint (0.01 % in 4 s here)
    assert np.all(np.diff(e) <= 1e-5 * e.max())
    assert e[-1] <= e[900] * (1 + 2e-4)
    assert e[-1] < 0.5 * e.max()
    assert max(abs(v) for v in rel[-500:]) < 1e-9
    assert abs(x2 - x1) <= fmr / q.ks + 1e-9


def test_tyre_lifts_off_instead_of_pulling():
    """A post dropped fast: the wheel leaves it; the dynamic tyre load never goes below
    -static load (total tyre force >= 0)."""
    s = build_settings({"posts": {"velocity_limit_mps": 5.0}})
    m = make_model(s)
    q = QuarterCarParams()
    static = (q.m1 + q.m2) * GRAVITY
    loads = []
    for n in range(400):
        m.step([-0.08 if n > 10 else 0.0], [100.0], [100.0])
        loads.append(m.measure([0.0])[12])
    assert min(loads) == pytest.approx(-static, rel=0.02)
    assert min(loads) >= -static * 1.001


def test_post_tracks_setpoint_with_second_order_and_limits():
    s = build_settings({"posts": {"velocity_limit_mps": 0.3}})
    m = make_model(s)
    pos, vel = [], []
    for _ in range(500):
        m.step([0.05], [0.0], [0.0])
        p, v = m.post_state()
        pos.append(p[0])
        vel.append(v[0])
    assert pos[-1] == pytest.approx(0.05, abs=1e-5)
    assert max(vel) <= 0.3 + 1e-12
    s2 = build_settings({})
    m2 = make_model(s2)
    pos2 = []
    for _ in range(200):
        m2.step([0.001], [0.0], [0.0])
        pos2.append(m2.post_state()[0][0])
    overshoot = max(pos2) / 0.001 - 1
    assert overshoot == pytest.approx(math.exp(-0.7 * math.pi / math.sqrt(1 - 0.49)), abs=0.005)  # zeta 0.7


def _full_reference(sp4, p: FullCarParams, cs):
    """Eq. 4.54-4.60 written out from the chapter (f = 0, passive cs), corners A..D = FL, FR, RL, RR,
    z_A = x2 - a theta + t phi, z_B = x2 - a theta - t phi, z_C = x2 + b theta + t phi, z_D = ...
    Posts follow their setpoints through the servo model. Linear: solve_ivp RK45."""
    wn, zeta = 2 * math.pi * 40, 0.7
    ks = [p.ks_front, p.ks_front, p.ks_rear, p.ks_rear]
    al = [-p.a, -p.a, p.b, p.b]
    be = [p.t, -p.t, p.t, -p.t]
    n = len(sp4)

    def rhs(t, y):
        x2, th, ph = y[0:3]
        x1 = y[3:7]
        v2, vth, vph = y[7:10]
        v1 = y[10:14]
        x0, v0 = y[14:18], y[18:22]
        s = sp4[min(int(t / DT + 1e-9), n - 1)]
        F = []  # suspension force on the body at each corner, k (x1 - x2i) + c (x1' - x2i')
        for i in range(4):
            z = x2 + al[i] * th + be[i] * ph
            zd = v2 + al[i] * vth + be[i] * vph
            F.append(ks[i] * (x1[i] - z) + cs * (v1[i] - zd))
        a2 = sum(F) / p.m2  # 4.54
        ath = (p.b * (F[2] + F[3]) - p.a * (F[0] + F[1])) / p.i_pitch  # 4.55
        aph = (p.t * (F[0] - F[1]) + p.t * (F[2] - F[3])) / p.i_roll  # 4.56
        a1 = [(p.kt * (x0[i] - x1[i]) - F[i]) / p.m1 for i in range(4)]  # 4.57-4.60
        a0 = [wn * wn * (s[i] - x0[i]) - 2 * zeta * wn * v0[i] for i in range(4)]
        return [v2, vth, vph, *v1, a2, ath, aph, *a1, *v0, *a0]

    ts = np.arange(n + 1) * DT
    sol = solve_ivp(rhs, (0, ts[-1]), [0.0] * 22, t_eval=ts, rtol=1e-9, atol=1e-12, max_step=DT)
    return sol.y


def test_full_car_matches_chapter_equations():
    """One corner (FL) driven: heave, pitch and roll of the plant equal an independent
    integration of eq. 4.54-4.60 (passive, F_MR = 0), within 0.5 %."""
    s = build_settings({"plant": {"model": "full"}, "full": {"tyre_liftoff": False}})
    m = make_model(s)
    p = s.full_params()
    sp4 = [[0.01 * math.sin(2 * math.pi * 3.0 * n * DT), 0.0, 0.0, 0.0] for n in range(500)]
    ref = _full_reference(sp4, p, s.damper.cs)
    got = [m.car.state]
    for sp in sp4:
        m.step(sp, [0.0] * 4, [0.0] * 4)
        got.append(m.car.state)
    got = np.array(got).T  # plant order: [x2, th, ph, x1 x4, velocities..., x0 x4, x0' x4]
    for k, name in enumerate(("heave", "pitch", "roll")):
        err = np.max(abs(got[k] - ref[k])) / np.max(abs(ref[k]))
        assert err < 0.005, name


def test_full_car_geometry_and_static_loads():
    p = FullCarParams()
    P = corner_geometry(p)
    assert P[0] == [1.0, -1.4, 0.45] and P[3] == [1.0, 1.7, -0.45]
    loads = static_tyre_loads(p)
    assert sum(loads) == pytest.approx((p.m2 + 4 * p.m1) * GRAVITY)
    assert loads[0] > loads[2]  # CG nearer the front axle (a < b)


def test_full_car_symmetric_input_gives_no_roll():
    s = build_settings({"plant": {"model": "full"}})
    m = make_model(s)
    for n in range(300):
        v = 0.01 * math.sin(2 * math.pi * 2 * n * DT)
        m.step([v, v, 0.5 * v, 0.5 * v], [200.0] * 4, [200.0] * 4)
    x = m.car.state
    assert abs(x[2]) < 1e-9 * abs(x[0]) and abs(x[0]) > 1e-4 and abs(x[1]) > 1e-5


def test_bench_force_is_bingham():
    s = build_settings({"plant": {"model": "bench"}})
    m = make_model(s)
    d = s.damper
    for n in range(1500):  # ramp at 4 mm/s
        m.step([0.004 * n * DT], [0.0], [0.0])
    force, _, v = m.measure([1.0])
    assert v == pytest.approx(0.004, rel=0.05)  # ZOH setpoint stairs: the rod velocity ripples
    assert force == pytest.approx(d.cs * v + d.coulomb_force(1.0), rel=1e-4)
    m2 = make_model(s)
    for n in range(1500):
        m2.step([-0.004 * n * DT], [0.0], [0.0])
    force, _, v = m2.measure([0.5])
    assert v < 0 and force == pytest.approx(d.cs * v - d.coulomb_force(0.5), rel=1e-4)


def test_full_car_tyres_lift_off_per_corner():
    s = build_settings({"plant": {"model": "full"}, "posts": {"velocity_limit_mps": 5.0}})
    m = make_model(s)
    static = static_tyre_loads(s.full_params())
    low = [0.0] * 4
    for n in range(400):
        m.step([-0.08 if n > 10 else 0.0, 0.0, -0.08 if n > 10 else 0.0, 0.0], [50.0] * 4, [50.0] * 4)
        loads = m.measure([0.0] * 4)[12:16]
        low = [min(a, b) for a, b in zip(low, loads)]
    for c in (0, 2):  # the dropped (left) posts: the tyres leave them, never pull
        assert low[c] == pytest.approx(-static[c], rel=0.02)
        assert low[c] >= -static[c] * 1.001
