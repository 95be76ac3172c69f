"""The plant's generated steppers (rig.plant.linear) against the plain formulation they replace.

`ReferenceCar` is the substep loop as it was written before it was generated as plain float
code (numpy product into a fresh array, PGS and tyre compressions as separate functions): the
test reference only. Both steppers must give the same trajectory (to 1e-9 of its scale; they
do the same float operations in the same order, so in practice exactly), with stick-slip, sign
changes and tyre lift-off on every corner.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig.plant.linear import CornerCar
from rig.plant.models.full import FullModel
from rig.plant.models.quarter import QuarterModel
from rig.plant.settings import build_settings


class ReferenceCar(CornerCar):
    """CornerCar.step in its plain form (test reference)."""

    def __init__(self, mats, dt, substeps, **kw):
        super().__init__(mats, dt, substeps, **kw)
        self.za = np.zeros(self.n + 3 * self.p)

    def reset(self) -> None:
        super().reset()
        self.za[:] = 0.0

    def _pgs_ref(self, v, F, f):
        G, gid, p = self.G, self.Ginv_diag, self.p
        f = list(f)
        for _ in range(self.sweeps):
            c = []
            for i in range(p):
                x = v[i]
                for j in range(p):
                    if j != i and G[i][j] != 0.0:
                        x = x - G[i][j] * f[j]
                x = x * gid[i]
                x = F[i] if x > F[i] else (-F[i] if x < -F[i] else x)
                c.append(x - f[i])
                f[i] = x
            if sum(abs(ci) for ci in c) < 1e-6:
                break
        return f

    def _tgf_ref(self, tc, f):
        out = []
        for i, row in enumerate(self.TGf):
            acc = tc[i]
            for j, cij in enumerate(row):
                if cij != 0.0:
                    acc = acc + cij * f[j]
            out.append(acc)
        return out

    def step(self, setpoints, fmr_start, fmr_end) -> None:
        p, n, N = self.p, self.n, self.substeps
        za, M2 = self.za, self.M2
        self.s = list(setpoints)
        za[:n] = self.x
        za[n:n + p] = setpoints
        za[n + 2 * p:] = 0.0
        f = self.f
        liftoff, gmin = self.liftoff, self._gmin
        lifted = any(self.l)
        for k in range(N):
            w = (k + 0.5) / N
            if liftoff and (lifted or min(self.tc) < -gmin):
                self._predict_lift(za)
            xe = M2 @ za
            vals = xe[n:].tolist()
            v, tc = vals[:p], vals[p:]
            if liftoff and (lifted or min(self.tc) < -gmin or min(tc) < -gmin):
                if self._correct_lift(xe, tc):
                    vals = xe[n:].tolist()
                    v, tc = vals[:p], vals[p:]
                    za[n + p:n + 2 * p] = self.l
                lifted = any(self.l)
            F = [a + w * (b - a) for a, b in zip(fmr_start, fmr_end)]
            f = self._pgs_ref(v, F, f)
            za[:n] = xe[:n]
            za[n + 2 * p:] = f
            self.tc = self._tgf_ref(tc, f)
        self.f = list(f)
        self.x[:] = xe[:n] + self.Gf @ f
        self._limit_posts()


def _drive(n, amp, p):
    """Post setpoints and Coulomb force magnitudes of sample n: a chirp up to the wheel hop,
    phase-shifted per corner, with force steps (stick-slip) and a large-amplitude part that
    lifts the tyres."""
    t = n * 0.002
    f = 0.5 + 7.0 * t / 2.0
    sp = [amp * math.sin(2 * math.pi * f * t + 0.7 * i) for i in range(p)]
    fa = [(200.0 if (n // 40 + i) % 3 else 900.0) for i in range(p)]
    fb = [(200.0 if ((n + 1) // 40 + i) % 3 else 900.0) for i in range(p)]
    return sp, fa, fb


@pytest.mark.parametrize("model_cls, model", [(QuarterModel, "quarter"), (FullModel, "full")])
def test_generated_stepper_matches_the_plain_formulation(model_cls, model):
    settings = build_settings({"plant": {"model": model}})
    m = model_cls(settings)
    posts = settings.section("posts")
    kw = dict(v_max=posts["velocity_limit_mps"], end_stop=posts["end_stop_m"], liftoff=True)
    ref = ReferenceCar(m.mats, settings.dt, settings.substeps, **kw)
    new = CornerCar(m.mats, settings.dt, settings.substeps, **kw)
    cars = [new, ref]
    if model == "quarter":
        cars.append(m.car)  # the scalar stepper the quarter model runs
    p = ref.p
    lifted = 0
    for n in range(2500):
        amp = 0.02 if n < 1500 else 0.06  # then far beyond the tyres' static deflection
        sp, fa, fb = _drive(n, amp, p)
        for car in cars:
            car.step(sp, fa, fb)
        xr = ref.state
        scale = np.abs(xr).max() + 1e-12
        for car in cars[:1] + cars[2:]:
            assert np.abs(car.state - xr).max() <= 1e-9 * scale, (model, n)
            assert np.allclose(car.outputs(), ref.outputs(), rtol=1e-9, atol=1e-9 * 1e4), (model, n)
        lifted += any(ref.l)
    assert lifted > 50  # the lift-off branch was exercised


# ------------------------------------------------------------------ C substeps (rig/plant/_corner.c)
def test_corner_extension_is_built(monkeypatch):
    """setup.py builds rig.plant._corner on install; the machines have gcc and Python headers.
    The quarter model then runs it (unless RIG_PLANT_NATIVE=0, unset here)."""
    from rig.plant import linear

    monkeypatch.delenv("RIG_PLANT_NATIVE", raising=False)
    assert linear._native is not None
    assert QuarterModel(build_settings({"plant": {"model": "quarter"}})).car.native


@pytest.mark.parametrize("liftoff", [True, False])
def test_c_substeps_are_bit_identical_to_the_generated_python(liftoff):
    """The C Stepper does the generated code's float operations in the same order: every
    state, force, tyre compression and output must be equal, not merely close, through
    stick-slip, sign changes, tyre lift-off and the post velocity limit."""
    from rig.plant import linear

    if linear._native is None:
        pytest.skip("rig.plant._corner is not built (test_corner_extension_is_built fails)")
    settings = build_settings({"plant": {"model": "quarter"}})
    mats = QuarterModel(settings).mats
    posts = settings.section("posts")
    kw = dict(v_max=posts["velocity_limit_mps"], end_stop=posts["end_stop_m"], liftoff=liftoff)
    c_car = linear.ScalarCornerCar(mats, settings.dt, settings.substeps, native=True, **kw)
    py_car = linear.ScalarCornerCar(mats, settings.dt, settings.substeps, native=False, **kw)
    assert c_car.native and not py_car.native
    lifted = limited = 0
    for n in range(3000):
        amp = 0.02 if n < 1500 else (0.06 if n < 2500 else 0.2)  # lift-off, then the velocity limit
        sp, fa, fb = _drive(n, amp, 1)
        for car in (c_car, py_car):
            car.step(sp, fa, fb)
        assert c_car.xl == py_car.xl, n
        assert (c_car.f0, c_car.tc0, c_car.l0) == (py_car.f0, py_car.tc0, py_car.l0), n
        assert c_car.outputs() == py_car.outputs(), n
        lifted += py_car.l0 != 0.0
        limited += abs(py_car.xl[py_car._pv0]) >= py_car.v_max
    assert (lifted > 50) == liftoff  # the lift-off branch was exercised (or is off)
    assert limited > 0


@pytest.mark.parametrize("value", ["0", "false", "off"])
def test_plant_native_env_switch(monkeypatch, value):
    """RIG_PLANT_NATIVE=0 runs the generated Python substeps (the reference); it is read as
    RIGVBUS_NATIVE is (rig.native), so "false" and "off" do the same."""
    monkeypatch.setenv("RIG_PLANT_NATIVE", value)
    assert not QuarterModel(build_settings({"plant": {"model": "quarter"}})).car.native


def test_c_stepper_refuses_bad_shapes():
    from rig.plant import linear

    if linear._native is None:
        pytest.skip("rig.plant._corner is not built")
    for rows in (2, 4, 100):  # too many rows: refused before any is stored (was a heap overflow)
        with pytest.raises(ValueError, match=f"M has {rows} rows, expected 3"):
            linear._native.Stepper([[0.0, 0.0, 7.0]] * rows, [1.0], 0.0, 1.0, True, 0.0, 1.0, 0.01, [[0.0] * 4])
    with pytest.raises(ValueError, match="row: 2 values"):
        linear._native.Stepper([[0.0] * 2] * 3, [1.0], 0.0, 1.0, True, 0.0, 1.0, 0.01, [[0.0] * 4])
    with pytest.raises(ValueError, match=r"C has 65 rows \(0 to 64\)"):
        linear._native.Stepper([[0.0] * 3] * 3, [1.0], 0.0, 1.0, True, 0.0, 1.0, 0.01, [[0.0] * 4] * 65)
    st = linear._native.Stepper([[0.0] * 3] * 3, [1.0], 0.0, 1.0, True, 0.0, 1.0, 0.01, [[0.0] * 4])
    with pytest.raises(TypeError, match=r"out\(x, s, f, l\)"):
        st.out([0.0], 0.0, 0.0)
    with pytest.raises(RuntimeError, match="already initialised"):
        st.__init__([[0.0] * 3] * 3, [1.0], 0.0, 1.0, True, 0.0, 1.0, 0.01, [[0.0] * 4])
    failed = linear._native.Stepper.__new__(linear._native.Stepper)
    with pytest.raises(ValueError):
        failed.__init__([[0.0] * 3] * 4, [1.0], 0.0, 1.0, True, 0.0, 1.0, 0.01, [[0.0] * 4])
    with pytest.raises(RuntimeError, match="not initialised"):
        failed.step([0.0], 0.0, 1.0, 1.0, 4, 0.0, 0.0)
    with pytest.raises(ValueError, match="x: 2 values"):
        st.step([0.0, 0.0], 0.0, 1.0, 1.0, 4, 0.0, 0.0)
