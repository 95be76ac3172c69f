"""State-space models built from parameters (python-control StateSpace objects).

Quarter car with MR lag, eq. 4.34. Half car (eq. 4.1-4.3) and full car (eq. 4.54-4.61)
are added beside it.
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from controllers.params import QuarterCarParams

QUARTER_STATES = ("body_disp", "deflection", "body_vel", "deflection_rate")
QUARTER_OUTPUTS = ("body_accel", "deflection", "tyre_deflection")


@dataclass(frozen=True)
class QuarterCarModel:
    """Quarter car of eq. 4.34: x' = A x + B u(t - tau) + E w,  y = C x + D1 u + D2 w.

    State x = [x2, x2-x1, x2', x2'-x1'] (m, m, m/s, m/s); u = F_MR sgn(v) [N], the damper's
    controllable force acting to extend (positive u pushes body down, wheel up);
    w = x0, the post/road displacement [m]; y = [x2'', x2-x1, x1-x0] (m/s^2, m, m).
    D1 is -1/m2 (the seed prints +1/m2, a slip: it must agree with B).
    cs is the damper's viscous coefficient [N s/m], part of A.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    D1: np.ndarray
    D2: np.ndarray
    params: QuarterCarParams
    cs: float

    def statespace(self) -> control.StateSpace:
        """Continuous StateSpace with inputs [u, w] and outputs y."""
        return control.ss(
            self.A,
            np.hstack([self.B, self.E]),
            self.C,
            np.hstack([self.D1, self.D2]),
            inputs=["u", "w"],
            outputs=list(QUARTER_OUTPUTS),
            states=list(QUARTER_STATES),
        )


def quarter_car(params: QuarterCarParams | None = None, cs: float = 1317.0) -> QuarterCarModel:
    """Build eq. 4.34 for the given parameters; cs [N s/m] is the damper's viscous term."""
    p = params or QuarterCarParams()
    ks, kt, m2, m1 = p.ks, p.kt, p.m2, p.m1
    A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, -ks / m2, 0.0, -cs / m2],
            [kt / m1, -ks / m1 - kt / m1 - ks / m2, 0.0, -cs / m1 - cs / m2],
        ]
    )
    B = np.array([[0.0], [0.0], [-1.0 / m2], [-1.0 / m2 - 1.0 / m1]])
    E = np.array([[0.0], [0.0], [0.0], [-kt / m1]])
    C = np.array(
        [
            [0.0, -ks / m2, 0.0, -cs / m2],
            [0.0, 1.0, 0.0, 0.0],
            [1.0, -1.0, 0.0, 0.0],
        ]
    )
    D1 = np.array([[-1.0 / m2], [0.0], [0.0]])
    D2 = np.array([[0.0], [0.0], [-1.0]])
    return QuarterCarModel(A=A, B=B, E=E, C=C, D1=D1, D2=D2, params=p, cs=cs)
