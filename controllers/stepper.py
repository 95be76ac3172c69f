"""The quarter-car stepper of the in-process simulations: the exact zero-order-hold update

    x[k+1] = Phi x[k] + Gw w[k] + Gu u[k]

of a 4-state quarter car (sprung and unsprung mass) with a damper force u and a second input
w (the road; for an observer of the car, the measurement it is fed), discretised once by
controllers.discrete.zoh. It is split where the design simulation needs it: `free` gives the
response without the force, x_free = Phi x + Gw w, and `force` adds Gu u, so an implicit
damper law (the MR damper's Coulomb term of controllers.sim, solved from the free relative
velocity) can sit in between; `step` is the two in a row.

One car or a batch, the same matrices. Built from a batch (A of shape (b, 4, 4)), the state
is an array (b, 4) and one call steps every car at once with numpy (one batched product
Phi x; the GA-LQG simulation of controllers.design.ga_lqg, common random numbers: w may be
one number for the whole batch). Built from one car's matrices (A of shape (4, 4)), the
coefficients are Python floats and the state is a tuple of 4 floats: the design simulation
steps one car 10^4-10^5 times with an implicit force law in between, where numpy's per-call
cost (~6 us for a batch of 1 against ~1 us for the float arithmetic) would double its time.
The two agree to rounding (the batch sums the product in numpy's order).

Used by controllers.sim.simulate (one car, eq. 4.34's state) and
controllers.design.ga_lqg.simulate_lqg (a batch of plants, eq. 4.18's state, and their Kalman
filters). The plant process's car on posts (rig.plant.linear.CornerCar) is other physics
(servo posts, tyre lift-off, coupled corners, Coulomb forces solved by projected Gauss-Seidel)
and shares only the discretiser.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from controllers.discrete import zoh

N_STATES = 4

State = Any
"""The state: a tuple of 4 floats (one car) or an array of shape (b, 4) (a batch)."""


class QuarterCarStepper:
    """x[k+1] = Phi x[k] + Gw w[k] + Gu u[k] for one quarter car or a batch of them.

    A: (4, 4) or (b, 4, 4) continuous state matrix; Bu, Bw: the force and second-input
    columns, (4,) / (4, 1) for one car or (b, 4) / (b, 4, 1) for a batch; h [s] the step.
    Phi, Gu, Gw (arrays, (b, 4, 4) and (b, 4), b = 1 for one car) keep the discretised
    matrices."""

    def __init__(self, A: npt.ArrayLike, Bu: npt.ArrayLike, Bw: npt.ArrayLike, h: float) -> None:
        A = np.asarray(A, float)
        self.batched = A.ndim == 3
        A3 = A if self.batched else A[None]
        b = A3.shape[0]
        if A3.shape[1:] != (N_STATES, N_STATES):
            raise ValueError(f"a quarter car has {N_STATES} states, got A of shape {A.shape}")
        Bu3 = np.asarray(Bu, float).reshape(b, N_STATES)
        Bw3 = np.asarray(Bw, float).reshape(b, N_STATES)
        self.Phi = np.zeros((b, N_STATES, N_STATES))
        self.Gu = np.zeros((b, N_STATES))
        self.Gw = np.zeros((b, N_STATES))
        for i in range(b):
            Phi, Gam = zoh(A3[i], np.column_stack([Bu3[i], Bw3[i]]), h)
            self.Phi[i], self.Gu[i], self.Gw[i] = Phi, Gam[:, 0], Gam[:, 1]
        self.h = float(h)
        self._PhiT = np.ascontiguousarray(np.transpose(self.Phi, (0, 2, 1)))
        self._phi = self.Phi[0].tolist()  # one car: the coefficients as floats
        self._gu = self.Gu[0].tolist()
        self._gw = self.Gw[0].tolist()

    @property
    def size(self) -> int:
        """Cars in the batch (1 for one car)."""
        return self.Phi.shape[0]

    def zero(self) -> State:
        """The state at rest: 4 floats for one car, zeros of shape (b, 4) for a batch."""
        if self.batched:
            return np.zeros((self.size, N_STATES))
        return (0.0, 0.0, 0.0, 0.0)

    def free(self, x: State, w: Any) -> State:
        """Phi x + Gw w: the next state without the damper force. Batch: w one number for all
        or one per car (b,)."""
        if self.batched:
            return np.einsum("nj,nji->ni", x, self._PhiT) + self.Gw * np.asarray(w)[..., None]
        x0, x1, x2, x3 = x
        (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = self._phi
        g0, g1, g2, g3 = self._gw
        return (p00 * x0 + p01 * x1 + p02 * x2 + p03 * x3 + g0 * w,
                p10 * x0 + p11 * x1 + p12 * x2 + p13 * x3 + g1 * w,
                p20 * x0 + p21 * x1 + p22 * x2 + p23 * x3 + g2 * w,
                p30 * x0 + p31 * x1 + p32 * x2 + p33 * x3 + g3 * w)

    def force(self, xf: State, u: Any) -> State:
        """xf + Gu u: add the damper force u (held over the step) to a free response. Batch: u
        one number for all or one per car (b,)."""
        if self.batched:
            return xf + self.Gu * np.asarray(u)[..., None]
        g0, g1, g2, g3 = self._gu
        return (xf[0] + g0 * u, xf[1] + g1 * u, xf[2] + g2 * u, xf[3] + g3 * u)

    def step(self, x: State, u: Any, w: Any) -> State:
        """One step: Phi x + Gw w + Gu u."""
        return self.force(self.free(x, w), u)

    def gain(self, i: int) -> float:
        """Gu's component i for one car (the force's effect on state i over a step)."""
        return self._gu[i]
