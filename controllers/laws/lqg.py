"""LQG law (section 4.3.5, eq. 4.22-4.29) on the quarter car of eq. 4.34 with the road filter
of eq. 4.17: u = -Kc [x^, x0] (eq. 4.27), x^ from the per-corner estimator, x0 the measured
post displacement. Kc from controllers.lqg.design_lqg (the regulator half; the filter half
is the estimator, controllers.estimator, which runs outside the law).

Options: weights = (q_acc, q_def, q_tyre) on body acceleration, deflection and tyre
deflection, r = extra control weight [1/N^2] (added to the D1 feedthrough part), speed_m_s,
gq_n0 (the road the filter models), plus the ControlLaw options.
"""
from __future__ import annotations

from collections.abc import Sequence

from controllers.laws.base import ControlLaw, Measurement, check_positive


class LQGLaw(ControlLaw):
    """u = -Kc [x^, x0] (eq. 4.27-4.29)."""

    name = "lqg"

    def __init__(
        self,
        weights: tuple[float, float, float] = (1.0, 1e4, 1e5),
        r: float = 1e-7,
        speed_m_s: float = 70.0 / 3.6,
        gq_n0: float = 64e-6,
        **common,
    ) -> None:
        super().__init__(**common)
        from controllers.lqg import design_lqg, quarter_car_lqg_plant

        if len(tuple(weights)) != 3:
            raise ValueError(f"lqg weights must be 3 numbers (q_acc, q_def, q_tyre), got {weights!r}")
        q_acc, q_def, q_tyre = (check_positive("lqg weight", v, allow_zero=True) for v in weights)
        w = (q_acc, q_def, q_tyre)
        self.r = check_positive("lqg r", r)
        plant = quarter_car_lqg_plant(
            self.params, cs=self.damper.cs, speed_m_s=check_positive("lqg speed_m_s", speed_m_s),
            gq_n0=check_positive("lqg gq_n0", gq_n0), weights=w,
        )
        d = design_lqg(
            plant["A"], plant["B"], plant["C"], plant["D"], Q=plant["Q"], Nc=plant["Nc"],
            R=plant["R_acc"] + self.r, G=plant["G"], Q0=[[1.0]], R0=plant["R0"],
        )
        self.design = d
        self.weights = w
        self._kc = tuple(float(v) for v in d.Kc[0])

    def _wanted(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        k0, k1, k2, k3, k4 = self._kc
        x0, x1, x2, x3 = estimate
        return -(k0 * x0 + k1 * x1 + k2 * x2 + k3 * x3 + k4 * measurement.post_disp)

    def describe(self) -> dict:
        return {**super().describe(), "weights": list(self.weights), "r": self.r, "Kc": list(self._kc)}
