"""Sliding-mode control with input-lag compensation, eq. 4.35-4.38 (controller I), and the
same law designed with tau = 0 (controller II).

Per sample k (sample time dt, N = round(tau/dt) past outputs in a ring buffer):

    s_k   = G x_k + GB dt sum_{j=k-N}^{k-1} u_j + Gamma_k                  (eq. 4.35, the
            integral over the last tau seconds of the law's own commanded outputs, ZOH)
    u_k   = K x_k - (GB)^-1 (GE w_k + alpha sat(s_k / phi) + beta s_k)      (eq. 4.38)
    Gamma_{k+1} = Gamma_k - dt G (A + B K) x_k                              (eq. 4.36, Euler)

x = the estimate x^ = [x2, x2-x1, x2', x2'-x1'], w = the measured post displacement x0,
sat(.) the unit saturation with boundary layer phi (the chapter's f_sat; inside the layer the
reaching law is linear, s' = -(beta + alpha/phi) s).

What goes in the ring buffer: the force actually commanded, i.e. u after the semi-active
clip of ControlLaw.update (actuator 'mr'), not the wanted one. The integral term predicts
the forces that are still in flight through the lag tau; with u_j the forces that the
damper will really deliver, s' = GB u(t) - GB K x + GE w holds exactly whatever the plant
lag (derivation: docs in controllers/smc_design.py), so the clip error enters s as a bounded
disturbance GB (u_cmd - u_wanted) instead of a drifting integral of forces never produced.

Anti-windup (``anti_windup=True``, default). Under the semi-active clip the sliding
variable obeys s' = GB (u_cmd - u_wanted) - beta s: it integrates the clip error, and the
law later releases it as extra force at the wrong time (integral windup; in simulation this
doubles the RMS body acceleration). Back-calculation adds GB (u_cmd - u_wanted) to the
compensator, Gamma' = -G (A + B K) x - GB (u_cmd - u_wanted), so the clip does not enter s;
s still absorbs everything else (the real lag and force differing from the model).
With the ideal actuator the clip error is zero and the law is exactly eq. 4.35-4.38.

Predictor (``predictor='exact'``, the default). The integral of eq. 4.35 is the first-order
(e^{A xi} ~ I) form of the state predictor x(t + tau) = e^{A tau} x + int_0^tau e^{A xi} B
u(t - xi) dxi. With a semi-active damper the first-order form is not enough: 28 ms is about
100 degrees of phase at wheel hop, so the law decides on the sign of a v that has turned by
the time the force arrives. The exact predictor (controllers.smc_design.predictor_terms,
ZOH over the ring buffer of the law's own past outputs, post displacement held) replaces x
by z = x^(t + tau) in the surface, the gain and the compensator, and the semi-active clip
and the Bingham inverse use the predicted v. The road is taken as a ramp over the horizon,
w(t + s) = w + w' s, with w' the post velocity from successive post displacements through a
first-order filter (``wdot_filter_s``, default 10 ms): holding w instead mispredicts v on a
bump and made the body-acceleration peak worse than passive.

    s_k = G z_k + Gamma_k,  u_k = K z_k - (GB)^-1 (GE w_k + alpha sat(s_k/phi) + beta s_k),
    Gamma_{k+1} = Gamma_k - dt G (A + B K) z_k

so that on the nominal model the sliding motion is the delay-free x' = (A + B K) x.
``predictor='integral'`` keeps the chapter's literal eq. 4.35 (above); with tau = 0 both are
the same law (controller II). ``predictor='external'``: the caller predicts and passes the
predicted state z as the estimate (the full car, controllers.vehicle: one coupled predictor
with all four dampers' command histories); the law then runs the lines above on z with no
ring buffer of its own, its gains still designed for tau.

Gains come from controllers.smc_design (``gains='designed'``, the default: designed from the
model for the given tau) or the chapter's printed preset (``gains='chapter'``).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from controllers.laws.base import ControlLaw, Measurement, check_positive

PREDICTORS = ("exact", "integral", "external")


class SMCLaw(ControlLaw):
    """SMC of eq. 4.35-4.38.

    Options: tau [s] (the lag designed for, also the ring-buffer window; default 0.028),
    gains ('designed' or 'chapter', or an SMCGains), and overrides G, K (4 floats each),
    alpha [N], beta [1/s], phi (boundary layer, units of s), zeta (body damping ratio of the
    designed skyhook reference, default 0.6), plus the ControlLaw options.
    """

    name = "smc"

    def __init__(
        self,
        tau: float = 0.028,
        gains="designed",
        G: Sequence[float] | None = None,
        K: Sequence[float] | None = None,
        alpha: float | None = None,
        beta: float | None = None,
        phi: float | None = None,
        anti_windup: bool = True,
        zeta: float | None = None,
        predictor: str = "exact",
        wdot_filter_s: float = 0.01,
        **common,
    ) -> None:
        super().__init__(**common)
        from controllers import smc_design  # local: smc_design imports the laws' helpers

        self.tau = check_positive("smc tau", tau, allow_zero=True)
        g = smc_design.resolve_gains(gains, tau=self.tau, params=self.params, damper=self.damper, zeta=zeta)
        g = g.replace(G=G, K=K, alpha=alpha, beta=beta, phi=phi)
        self.gains = g
        mats = smc_design.surface_terms(g, self.params, self.damper.cs)
        self._G = tuple(float(v) for v in g.G)
        self._K = tuple(float(v) for v in g.K)
        self._h = tuple(float(v) for v in mats["h"])  # G (A + B K)
        self._gb = float(mats["GB"])
        self._ge = float(mats["GE"])
        self._alpha, self._beta, self._phi = float(g.alpha), float(g.beta), float(g.phi)
        if predictor not in PREDICTORS:
            raise ValueError(f"smc predictor must be one of {', '.join(PREDICTORS)}, got {predictor!r}")
        self.predictor = predictor
        # 'external': the caller predicts (controllers.vehicle, the full car) and passes the
        # predicted state as the estimate; the law keeps no ring of its own
        self._n = 0 if predictor == "external" else int(round(self.tau / self.dt))
        self._gb_dt = self._gb * self.dt
        self.anti_windup = bool(anti_windup)
        self._wdot_gain = self.dt / (self.dt + check_positive("smc wdot_filter_s", wdot_filter_s, allow_zero=True))
        self._pred: tuple[tuple, tuple, tuple, tuple] | None = None  # set for the exact predictor
        if predictor == "exact" and self._n:
            rows = [self._G, self._K, (0.0, 0.0, 0.0, 1.0), self._h]
            terms = smc_design.predictor_terms(self.params, self.damper.cs, self.dt, self._n, rows)
            # per ring slot j (oldest first): the 4 row weights; and x and w weights per row
            self._pred = (
                tuple(t["x"] for t in terms),
                tuple(zip(*(t["u"] for t in terms))),
                tuple(t["w"] for t in terms),
                tuple(t["wdot"] for t in terms),
            )
        self._z = (0.0, 0.0, 0.0, 0.0)  # row projections of the prediction: G z, K z, v(t+tau), h z
        self._reset()

    def _reset(self) -> None:
        self._ring = [0.0] * max(self._n, 1)
        self._pos = 0
        self._sum = 0.0
        self._gamma = 0.0
        self.last_s = 0.0
        self._w_prev: float | None = None
        self._wdot = 0.0

    def _predict(self, measurement: Measurement, estimate: Sequence[float]) -> tuple[float, float, float, float]:
        """(G z, K z, v(t + tau), h z) of the predicted state z (exact predictor)."""
        x0, x1, x2, x3 = estimate
        assert self._pred is not None  # called for the exact predictor only
        wx, wu, ww, wwd = self._pred
        w = measurement.post_disp
        if self._w_prev is not None:
            self._wdot += self._wdot_gain * ((w - self._w_prev) / self.dt - self._wdot)
        self._w_prev = w
        wd = self._wdot
        acc = [r[0] * x0 + r[1] * x1 + r[2] * x2 + r[3] * x3 + ww[i] * w + wwd[i] * wd for i, r in enumerate(wx)]
        ring, pos, n = self._ring, self._pos, self._n
        a0, a1, a2, a3 = acc
        for j in range(n):
            u = ring[(pos + j) % n]
            c0, c1, c2, c3 = wu[j]
            a0 += c0 * u
            a1 += c1 * u
            a2 += c2 * u
            a3 += c3 * u
        return a0, a1, a2, a3

    def _clip_velocity(self, estimate: Sequence[float]) -> float:
        return self._z[2] if self._pred is not None else estimate[3]

    def _wanted(self, measurement: Measurement, estimate: Sequence[float]) -> float:
        if self._pred is not None:  # G z and K z of the predicted state
            gz, kz, _, _ = self._z = self._predict(measurement, estimate)
        else:  # eq. 4.35 as printed: G x + GB * (sum of the ring) dt
            x0, x1, x2, x3 = estimate
            g0, g1, g2, g3 = self._G
            k0, k1, k2, k3 = self._K
            gz = g0 * x0 + g1 * x1 + g2 * x2 + g3 * x3 + self._gb_dt * self._sum
            kz = k0 * x0 + k1 * x1 + k2 * x2 + k3 * x3
        s = gz + self._gamma
        self.last_s = s
        z = s / self._phi
        sat = 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)
        return kz - (self._ge * measurement.post_disp + self._alpha * sat + self._beta * s) / self._gb  # eq. 4.38

    def _record(self, u: float, estimate: Sequence[float]) -> None:
        if self._pred is not None:
            dg = self._z[3]
        else:
            h0, h1, h2, h3 = self._h
            dg = h0 * estimate[0] + h1 * estimate[1] + h2 * estimate[2] + h3 * estimate[3]
        if self.anti_windup:
            dg += self._gb * (u - self.last_wanted)
        self._gamma -= self.dt * dg
        if self._n:
            pos = self._pos
            self._sum += u - self._ring[pos]
            self._ring[pos] = u
            pos += 1
            if pos == self._n:
                pos = 0
                self._sum = math.fsum(self._ring)  # no drift of the running sum
            self._pos = pos

    def describe(self) -> dict:
        return {
            **super().describe(),
            "tau_s": self.tau,
            "ring_samples": self._n,
            "predictor": self.predictor,
            "GB": self._gb,
            "GE": self._ge,
            **self.gains.as_dict(),
        }


class ControllerI(SMCLaw):
    """Controller I: the SMC designed for the damper lag tau (default 28 ms, Table 4.4)."""

    name = "controller_i"


class ControllerII(SMCLaw):
    """Controller II: the same SMC designed with tau = 0 (no ring buffer, K for no lag)."""

    name = "controller_ii"

    def __init__(self, **options) -> None:
        if options.get("tau", 0.0) not in (0, 0.0):
            raise ValueError("controller_ii is the SMC designed with tau = 0; use controller_i or smc for tau > 0")
        options["tau"] = 0.0
        super().__init__(**options)
