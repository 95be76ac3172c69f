"""Car on posts: linear part (springs, viscous damping, tyres, servo posts) discretised exactly,
plus the MR dampers' Coulomb forces solved implicitly per substep.

Continuous model (deviations from static equilibrium, SI):

    Mq q'' = -K q - C q' + Kin x0 + Bf f + Bl l           (eq. 4.33 / 4.54-4.60)
    x0''   = wn^2 (s - x0) - 2 zeta wn x0'                  (servo post, per corner)

q = [body DOFs qb, wheel x1 per corner]; corner i's body point is z_i = P_i qb, its
suspension deflection d_i = z_i - x1_i and relative velocity v_i = z_i' - x1_i'.
The suspension force on the body at corner i is -(ks_i d_i + cs_i v_i + f_i), on the wheel
the opposite; f_i = F_MR,i sgn(v_i) is the Bingham Coulomb part (eq. 4.32). l_i corrects the
tyre force when the tyre lifts off (total tyre force clamped at 0, see `CornerCar`).

Time stepping over a substep h (state X = [q, q', x0, x0']):

    X_free = Phi X + Gs s + Gl l                  exact ZOH (matrix exponential)
    v      = v_free - G f,   G = -J Gf            relative velocities at the end of the step
    f_i in F_MR,i * Sgn(v_i)                      set-valued sign: f = F sgn(v) when moving,
                                                  |f| <= F with v = 0 when the damper sticks
    X      = X_free + Gf f

The set-valued sign is solved by projected Gauss-Seidel (exact for one corner, converged in a
few sweeps for four since G is strongly diagonally dominant). This is the implicit
(Moreau-type) treatment of Coulomb friction: stable at any step, no chatter at v = 0, and
the damper can stick (hold a force below F_MR with no relative motion) as a real MR damper
below its yield force does. Accuracy is first order in h at sign changes only; the linear
part (the 1.2 Hz body and 11 Hz wheel-hop modes) is exact. While a damper sticks, the
velocity constraint holds at substep ends only, so the spring preload it holds drifts by
O(h^2) (energy +0.01 % in 4 s at the default 4 substeps). tests/test_plant_physics.py checks
the stepper against solve_ivp: 0.15 % of peak with stick-slip at 2 Hz, 2.2 % near the wheel
hop with tyre lift-off (first order at the contact and sign switches; < 1 % at 16 substeps).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from controllers.discrete import zoh as discretise
from rig.native import native_wanted

if TYPE_CHECKING:
    import types

_native: types.ModuleType | None
try:  # the one-corner substeps in C (rig/plant/_corner.c, built by setup.py; optional)
    from rig.plant import _corner as _native
except ImportError:  # not built: the generated Python code runs (same results)
    _native = None


@dataclass
class CarMatrices:
    """Continuous matrices of the car on posts; p corners, nb body DOFs, n = 2(nb+p)+2p."""

    A: np.ndarray  # (n, n)
    Bs: np.ndarray  # (n, p) post setpoints [m]
    Bf: np.ndarray  # (n, p) Coulomb forces [N], positive along v
    Bl: np.ndarray  # (n, p) tyre lift-off correction forces on the wheels [N]
    J: np.ndarray  # (p, n) relative velocity v_i
    Cy: np.ndarray  # (5p, n) outputs: post, deflection, wheel accel, tyre load, body accel
    Dy: np.ndarray  # (5p, 3p) output feedthrough of [s, f, l]
    T: np.ndarray  # (p, n) tyre compression x0 - x1 [m]
    post_pos: tuple[int, ...]  # state indices of x0_i
    post_vel: tuple[int, ...]  # state indices of x0_i'
    static_load: tuple[float, ...]  # static tyre load per corner [N]
    kt: tuple[float, ...]


def build_car(Mb: npt.ArrayLike, P: npt.ArrayLike, m1, ks, cs, kt, static_load, wn: float,
              zeta: float) -> CarMatrices:
    """Assemble the continuous model of the module doc. Mb (nb, nb) body mass matrix, P (p, nb)
    corner participation, m1/ks/cs/kt per corner (kg, N/m, N s/m, N/m), wn [rad/s], zeta."""
    Mb = np.atleast_2d(np.asarray(Mb, float))
    P = np.atleast_2d(np.asarray(P, float))
    p, nb = P.shape
    m1, ks, cs, kt = (np.asarray(v, float).reshape(p) for v in (m1, ks, cs, kt))
    nq = nb + p
    Mq = np.zeros((nq, nq))
    Mq[:nb, :nb] = Mb
    Mq[nb:, nb:] = np.diag(m1)
    D = np.hstack([P, -np.eye(p)])  # d = D q
    K = D.T @ np.diag(ks) @ D
    K[nb:, nb:] += np.diag(kt)
    C = D.T @ np.diag(cs) @ D
    Kin = np.vstack([np.zeros((nb, p)), np.diag(kt)])
    Bfq = -D.T
    Blq = np.vstack([np.zeros((nb, p)), np.eye(p)])
    Mi = np.linalg.inv(Mq)
    n = 2 * nq + 2 * p
    iq, iv, i0, i0v = slice(0, nq), slice(nq, 2 * nq), slice(2 * nq, 2 * nq + p), slice(2 * nq + p, n)
    A = np.zeros((n, n))
    A[iq, iv] = np.eye(nq)
    A[iv, iq] = -Mi @ K
    A[iv, iv] = -Mi @ C
    A[iv, i0] = Mi @ Kin
    A[i0, i0v] = np.eye(p)
    A[i0v, i0] = -wn * wn * np.eye(p)
    A[i0v, i0v] = -2.0 * zeta * wn * np.eye(p)
    Bs = np.zeros((n, p))
    Bs[i0v, :] = wn * wn * np.eye(p)
    Bf = np.zeros((n, p))
    Bf[iv, :] = Mi @ Bfq
    Bl = np.zeros((n, p))
    Bl[iv, :] = Mi @ Blq
    J = np.zeros((p, n))
    J[:, iv] = D
    T = np.zeros((p, n))
    T[:, i0] = np.eye(p)
    T[:, nb:nq] = -np.eye(p)
    # outputs
    acc = A[iv, :]  # q'' rows
    acc_in = np.hstack([Bs[iv], Bf[iv], Bl[iv]])  # (nq, 3p)
    Cy = np.zeros((5 * p, n))
    Dy = np.zeros((5 * p, 3 * p))
    Cy[0:p, i0] = np.eye(p)  # post x0
    Cy[p:2 * p, iq] = D  # deflection
    Cy[2 * p:3 * p] = acc[nb:nq]  # wheel accel
    Dy[2 * p:3 * p] = acc_in[nb:nq]
    Cy[3 * p:4 * p] = np.diag(kt) @ T  # dynamic tyre load kt (x0 - x1) + l
    Dy[3 * p:4 * p, 2 * p:3 * p] = np.eye(p)
    Cy[4 * p:5 * p] = P @ acc[:nb]  # body accel at the corner
    Dy[4 * p:5 * p] = P @ acc_in[:nb]
    return CarMatrices(
        A=A, Bs=Bs, Bf=Bf, Bl=Bl, J=J, Cy=Cy, Dy=Dy, T=T,
        post_pos=tuple(range(2 * nq, 2 * nq + p)), post_vel=tuple(range(2 * nq + p, n)),
        static_load=tuple(float(v) for v in static_load), kt=tuple(float(v) for v in kt),
    )


class CornerCar:
    """The stepper of the module doc for one car (quarter: p = 1, full: p = 4).

    Tyre lift-off: the tyre cannot pull, so the total tyre force (static load + kt (x0 - x1))
    is clamped at 0. A lifted corner gets the correction l_i = -static_i - kt_i (x0_i - x1_i),
    held over the substep, evaluated at the substep's midpoint (predictor from the start,
    corrector from the predicted end; linear in l, so the correction is one extra product).

    Post limits: after each sample the post velocity is clipped to +-v_max and the position
    to the end stops +-end_stop (velocity zeroed there).
    """

    def __init__(self, mats: CarMatrices, dt: float, substeps: int, v_max: float = math.inf,
                 end_stop: float = math.inf, liftoff: bool = True, pgs_sweeps: int = 4):
        self.m = mats
        self.p = p = mats.Bs.shape[1]
        self.n = n = mats.A.shape[0]
        self.substeps = int(substeps)
        self.h = h = dt / self.substeps
        B = np.hstack([mats.Bs, mats.Bl, mats.Bf])
        Phi, Gam = discretise(mats.A, B, h)
        Gs, Gl, Gf = Gam[:, :p], Gam[:, p:2 * p], Gam[:, 2 * p:]
        # one product gives X_free and v_free: rows [X; J X] of [Phi Gs Gl] [X; s; l]
        top = np.hstack([Phi, Gs, Gl])
        self.M = np.vstack([top, mats.J @ top, mats.T @ top])
        self.TGf = (mats.T @ Gf).tolist()
        self.Gf = Gf
        G = -(mats.J @ Gf)
        self.G = G.tolist()
        self.Ginv_diag = [1.0 / float(G[i][i]) for i in range(p)]
        if min(np.diag(G)) <= 0:
            raise ValueError("damper force does not reduce its relative velocity (bad model)")
        self.sweeps = 1 if p == 1 else pgs_sweeps
        # numpy path: za = [X_free, s, l, f] with the true state X = X_free + Gf f, so one
        # product M2 za gives the next free response (and its v, tyre compression) directly
        self.M2 = np.hstack([self.M, self.M[:, :n] @ Gf])
        self.Ml = self.M2[:, n + p:n + 2 * p].copy()  # columns of the lift-off forces
        # the product's input [X_free, s, l, f] and output [X_free', v, tc], two buffers in turn
        self._za, self._zb = np.zeros(n + 3 * p), np.zeros(n + 3 * p)
        self._bufs = tuple(a for z in (self._za, self._zb) for a in (z, z[:n + 2 * p], z[n:n + 2 * p]))
        self.x = np.zeros(n)
        self.s = [0.0] * p
        self.f = [0.0] * p  # Coulomb forces of the last substep [N]
        self.l = [0.0] * p
        self.tc = [0.0] * p
        self.v_max = v_max
        self.end_stop = end_stop
        self.liftoff = liftoff
        self.lift_gap = [float(s / k) for s, k in zip(mats.static_load, mats.kt)]  # x1 - x0 at lift [m]
        self._gmin = 0.5 * min(self.lift_gap)  # closer than this to lifting: run the lift-off logic
        self.Cy = mats.Cy
        self.Dy = mats.Dy
        self._in = np.zeros(3 * p)
        self._pp = mats.post_pos
        self._pv = mats.post_vel
        assert list(self._pp) + list(self._pv) == list(range(self._pp[0], n)), "posts are the last states"
        self._post = [0.0] * (2 * p)
        self._substeps = self._make_step()

    def _make_step(self) -> Callable[..., None]:
        """The substep loop of `step` as plain code for this car: projected Gauss-Seidel for
        f_i in F_i Sgn(v_free_i - sum_j G_ij f_j) (warm start from the last substep's forces;
        stops when a sweep changes them by < 1e-6 N in all), force interpolation and tyre
        compressions in floats with G and T Gf baked in; numpy does only the product of each
        substep (into one of two buffers, which take turns as input and output)."""
        p, n = self.p, self.n
        r = range(p)
        fs, vs, ts = [f"f{i}" for i in r], [f"v{i}" for i in r], [f"t{i}" for i in r]
        G, gid, TGf = self.G, self.Ginv_diag, self.TGf
        tmin = f"min({', '.join(ts)})" if p > 1 else ts[0]
        L = ["def step(car, s, Fa, Fb):",
             "    A, Ao, Avt, B, Bo, Bvt = car._bufs",
             f"    A[:{n}] = car.x",
             f"    A[{n}:] = [*s, *car.l{', 0.0' * p}]",
             f"    {', '.join(f'Fa{i}' for i in r)}, = Fa",
             f"    {', '.join(f'Fb{i}' for i in r)}, = Fb",
             f"    {', '.join(fs)}, = car.f",
             "    tc = car.tc",
             "    liftoff = car.liftoff",
             "    lifted = any(car.l)",
             f"    N = {self.substeps}",
             "    for k in range(N):",
             "        w = (k + 0.5) / N",
             f"        if liftoff and (lifted or min(tc) < {-self._gmin!r}):",
             "            car._predict_lift(A)",
             "        dot(M2, A, out=Bo)",
             f"        {', '.join(vs + ts)}, = Bvt.tolist()",
             f"        if liftoff and (lifted or min(tc) < {-self._gmin!r} or {tmin} < {-self._gmin!r}):",
             f"            if car._correct_lift(Bo, [{', '.join(ts)}]):",
             f"                {', '.join(vs + ts)}, = Bvt.tolist()",
             "            lifted = any(car.l)"]
        L += [f"        F{i} = Fa{i} + w * (Fb{i} - Fa{i})" for i in r]
        L.append(f"        for _ in range({self.sweeps}):")
        for i in r:
            terms = "".join(f" - {G[i][j]!r} * f{j}" for j in r if j != i and G[i][j] != 0.0)
            L.append(f"            x = (v{i}{terms}) * {gid[i]!r}")
            L.append(f"            x = F{i} if x > F{i} else (-F{i} if x < -F{i} else x)")
            L.append(f"            c{i} = x - f{i}")
            L.append(f"            f{i} = x")
        L.append("            if " + " + ".join(f"abs(c{i})" for i in r) + " < 1e-6:")
        L.append("                break")
        L.append(f"        B[{n}:] = [*s, *car.l, {', '.join(fs)}]")
        tc_terms = [" + ".join([f"t{i}"] + [f"{c!r} * f{j}" for j, c in enumerate(row) if c != 0.0])
                    for i, row in enumerate(TGf)]
        L.append(f"        car.tc = tc = [{', '.join(tc_terms)}]  # tyre compression at the end of the substep")
        L.append("        A, Ao, Avt, B, Bo, Bvt = B, Bo, Bvt, A, Ao, Avt")
        L.append(f"    car.f = f = [{', '.join(fs)}]")
        L.append(f"    car.x[:] = A[:{n}] + Gf @ f")
        ns: dict = {"dot": np.dot, "M2": self.M2, "Gf": self.Gf}
        exec("\n".join(L), ns)
        return ns["step"]

    def reset(self) -> None:
        self._za[:] = 0.0
        self._zb[:] = 0.0
        self.x[:] = 0.0
        self._post = [0.0] * (2 * self.p)
        self.f = [0.0] * self.p
        self.l = [0.0] * self.p
        self.tc = [0.0] * self.p

    def step(self, setpoints, fmr_start, fmr_end) -> None:
        """Advance one sample. setpoints: post setpoints [m] (p); fmr_start/fmr_end: Coulomb
        force magnitudes F_MR [N] at the start and end of the sample (linear in between).

        Per substep k (w = (k + 1/2)/N): lift-off predictor, one product M2 [X_free, s, l, f]
        -> [X_free', v, tc], lift-off corrector, PGS on v with F = F_start + w (F_end - F_start),
        tyre compression after the forces; at the end X = X_free + Gf f, then the post limits.
        """
        self.s = list(setpoints)
        self._substeps(self, setpoints, fmr_start, fmr_end)
        self._limit_posts()

    def _predict_lift(self, za: np.ndarray) -> None:
        """Predictor: lift-off forces from the tyre compression at the start of the substep,
        into the l columns of the product's input `za`."""
        l, tc = self.l, self.tc
        st, kt = self.m.static_load, self.m.kt
        changed = False
        for i, gap in enumerate(self.lift_gap):
            li = (-st[i] - kt[i] * tc[i]) if -tc[i] > gap else 0.0
            if li != l[i]:
                l[i] = li
                changed = True
        if changed:
            za[self.n + self.p:self.n + 2 * self.p] = l

    def _correct_lift(self, xe: np.ndarray, tce: list[float]) -> bool:
        """Corrector: lift-off forces from the tyre compression at mid-substep (start and the
        predicted end), applied to the free response through its (linear) l columns. Returns
        whether it changed anything."""
        l, tc = self.l, self.tc
        st, kt = self.m.static_load, self.m.kt
        lnew = []
        for i, gap in enumerate(self.lift_gap):
            tm = 0.5 * (tc[i] + tce[i])
            lnew.append((-st[i] - kt[i] * tm) if -tm > gap else 0.0)
        if lnew == l:
            return False
        xe += self.Ml @ (np.array(lnew) - np.array(l))
        self.l = lnew
        return True

    def _limit_posts(self) -> None:
        x, p, i0 = self.x, self.p, self._pp[0]  # posts: x[i0:i0+p] positions, then velocities
        post = x[i0:].tolist()
        self._post = post
        vm, es = self.v_max, self.end_stop
        changed = False
        for k in range(p):
            pos, vel = post[k], post[p + k]
            if vel > vm or vel < -vm:
                vel = vm if vel > 0 else -vm
                changed = True
            if pos > es or pos < -es:
                pos = es if pos > 0 else -es
                vel = min(vel, 0.0) if pos > 0 else max(vel, 0.0)
                changed = True
            post[k], post[p + k] = pos, vel
        if changed:
            x[i0:] = post

    def outputs(self) -> list[float]:
        """[x0 (p), d (p), wheel accel (p), dynamic tyre load (p), body accel (p)] at the
        current time, with the last substep's Coulomb and lift-off forces (SI)."""
        p = self.p
        u = self._in
        u[:p] = self.s
        u[p:2 * p] = self.f
        u[2 * p:] = self._lift_now() if self.liftoff else 0.0
        return (self.Cy @ self.x + self.Dy @ u).tolist()

    def _lift_now(self) -> list[float]:
        """Lift-off correction from the tyre compression at the current time."""
        st, kt = self.m.static_load, self.m.kt
        return [(-st[i] - kt[i] * tc) if -tc > gap else 0.0
                for i, (tc, gap) in enumerate(zip(self.tc, self.lift_gap))]

    def relative_velocity(self) -> list[float]:
        return (self.m.J @ self.x).tolist()

    def post_state(self) -> tuple[list[float], list[float]]:
        post, p = self._post, self.p
        return post[:p], post[p:]

    @property
    def state(self) -> np.ndarray:
        """Copy of X = [q, q', x0, x0'] (SI)."""
        return self.x.copy()


def _lin(row, names) -> str:
    terms = [f"{c!r}*{v}" for c, v in zip(row, names) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


class ScalarCornerCar(CornerCar):
    """CornerCar for one corner (p = 1) with the per-substep arithmetic generated as plain
    Python float code (same matrices, same algorithm; ~4x faster than numpy for 6 states).

    Where rig.plant._corner is built, its C `Stepper` runs that arithmetic instead (about
    5 us less per sample at 4 substeps): the same operations in the same order, so the
    results are bit-identical; ``native=False`` or ``RIG_PLANT_NATIVE=0`` keeps the generated
    Python code, the reference. `native` says which one runs."""

    def __init__(self, mats: CarMatrices, dt: float, substeps: int, v_max: float = math.inf,
                 end_stop: float = math.inf, liftoff: bool = True, native: bool | None = None):
        super().__init__(mats, dt, substeps, v_max=v_max, end_stop=end_stop, liftoff=liftoff)
        if self.p != 1:
            raise ValueError("ScalarCornerCar is for one corner")
        n = self.n
        xs = [f"x{i}" for i in range(n)]
        M = self.M.tolist()
        gf = self.Gf[:, 0].tolist()
        tgf = self.TGf[0][0]
        # lift-off: tyre force correction st - kt tc once the tyre compression tc < -gap
        self._st0, self._kt0, self._gap0 = st, kt, gap = -mats.static_load[0], mats.kt[0], self.lift_gap[0]
        L = ["def _step(x, s, Fa, Fb, N, tc, l):",
             f"    {', '.join(xs)}, = x",
             "    f = 0.0",
             "    for k in range(N):",
             "        F = Fa + (k + 0.5) / N * (Fb - Fa)"]
        if liftoff:
            L += [f"        l = ({st!r} - {kt!r} * tc) if -tc > {gap!r} else 0.0"]
        cols = xs + ["s", "l"]
        for i in range(n + 2):
            L.append(f"        y{i} = {_lin(M[i], cols)}")
        if liftoff:  # corrector: lift-off force from the tyre compression at mid-substep
            L += [f"        tm = 0.5 * (tc + y{n + 1})",
                  f"        ln = ({st!r} - {kt!r} * tm) if -tm > {gap!r} else 0.0",
                  "        if ln != l:",
                  "            d = ln - l",
                  "            l = ln"]
            for i in range(n + 2):
                c = M[i][n + 1]
                if c != 0.0:
                    L.append(f"            y{i} += {c!r} * d")
        L += [f"        fi = y{n} * {self.Ginv_diag[0]!r}",
              "        f = F if fi > F else (-F if fi < -F else fi)"]
        for i in range(n):
            L.append(f"        x{i} = y{i} + {gf[i]!r} * f" if gf[i] != 0.0 else f"        x{i} = y{i}")
        L.append(f"        tc = y{n + 1} + {tgf!r} * f")
        L.append(f"    return [{', '.join(xs)}], f, tc, l")
        Cy, Dy = mats.Cy.tolist(), mats.Dy.tolist()
        out_rows = [Cy[r] + Dy[r] for r in range(5)]  # over [x; s; f; l]
        L.append("def _out(x, s, f, l):")
        L.append(f"    {', '.join(xs)}, = x")
        L.append("    return [" + ", ".join(_lin(row, xs + ["s", "f", "l"]) for row in out_rows) + "]")
        ns: dict = {}
        exec("\n".join(L), ns)
        self._step, self._out = ns["_step"], ns["_out"]
        self.native = native_wanted(native, "RIG_PLANT_NATIVE", _native)
        if self.native:
            assert _native is not None  # native_wanted said it is built
            c = _native.Stepper(M, gf, tgf, self.Ginv_diag[0], liftoff, st, kt, gap, out_rows)
            self._step, self._out = c.step, c.out
        self.xl = [0.0] * n
        self.s = 0.0  # type: ignore[assignment]  # one corner: the setpoint as a float
        self.l0 = 0.0
        self.tc0 = 0.0
        self.f0 = 0.0
        self._pp0, self._pv0 = mats.post_pos[0], mats.post_vel[0]

    def reset(self) -> None:
        super().reset()
        self.xl = [0.0] * self.n
        self.s = self.l0 = self.tc0 = self.f0 = 0.0  # type: ignore[assignment]  # (s: see __init__)

    def step(self, setpoints, fmr_start, fmr_end) -> None:
        self.s = s = setpoints[0]
        xl, self.f0, self.tc0, self.l0 = self._step(self.xl, s, fmr_start[0], fmr_end[0], self.substeps,
                                                    self.tc0, self.l0)
        self.tc = [self.tc0]
        ip, iv = self._pp0, self._pv0
        vel, pos, vm, es = xl[iv], xl[ip], self.v_max, self.end_stop
        if vel > vm or vel < -vm:
            xl[iv] = vel = vm if vel > 0 else -vm
        if pos > es:
            xl[ip], xl[iv] = es, min(vel, 0.0)
        elif pos < -es:
            xl[ip], xl[iv] = -es, max(vel, 0.0)
        self.xl = xl

    def outputs(self) -> list[float]:
        l = 0.0
        if self.liftoff:  # `_lift_now` for the one corner
            tc = self.tc0
            if -tc > self._gap0:
                l = self._st0 - self._kt0 * tc
        return self._out(self.xl, self.s, self.f0, l)

    def relative_velocity(self) -> list[float]:
        return (self.m.J @ np.array(self.xl)).tolist()

    def post_state(self) -> tuple[list[float], list[float]]:
        return [self.xl[self._pp0]], [self.xl[self._pv0]]

    @property
    def state(self) -> np.ndarray:
        return np.array(self.xl)


def make_corner_car(mats: CarMatrices, dt: float, substeps: int, **kw) -> CornerCar:
    """The fastest stepper for the car: generated scalar code for one corner, numpy otherwise."""
    if mats.Bs.shape[1] == 1:
        return ScalarCornerCar(mats, dt, substeps, **kw)
    return CornerCar(mats, dt, substeps, **kw)
