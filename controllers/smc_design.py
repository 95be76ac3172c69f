"""Design of the delay-compensated SMC of eq. 4.35-4.38: the surface G, the gain K and the
reaching law (alpha, beta, phi), and the chapter's printed gains as a preset.

Why G hardly matters and K is everything (derivation, used for the design). With the plant
x' = A x + B u(t - tau) + E w and the surface of eq. 4.35-4.36,

    s' = G x' + GB (u(t) - u(t - tau)) - G (A + B K) x = GB u(t) - GB K x + GE w,

independent of the lag tau. The reaching law 4.37 (s' = -alpha sat(s/phi) - beta s) gives u
of eq. 4.38, s -> 0, and on s = 0 the law is u(t) = K x(t) - (GB)^-1 GE w(t), so the sliding
motion is x' = A x + B K x(t - tau) + (E w(t) - B (GB)^-1 GE w(t - tau)) (the chapter's 4.39
writes E (w(t) - w(t - tau)), which holds only when E lies in the range of B; it does not).
So: the sliding dynamics are set by K (with the lag), not by G; G enters only through the
scale GB and the road feed-forward GE/GB w. In Laplace terms the linearised loop of
controller I factors exactly as (lambda + beta_eff)/lambda * (1 - K (lambda I - A)^-1 B e^{-lambda tau})
(see controllers.delay.smc_loop): the reaching mode is decoupled and the rest is
x' = A x + B K x(t - tau).

The designed surface therefore takes G = (0, 0, -m2, 0): GB = 1 (s in N s) and GE = 0, so
no road feed-forward (the chapter's G gives GE/GB ~ 160 kN per metre of post displacement, which
pushes the body with 9.6 kN on a 6 cm bump). The skyhook-like reference goes into K:

K design ('skyhook-lmi', the default). The sliding motion x' = A x + B K x(t - tau) is made
the skyhook reference car: K = (0, 0, c_sky, 0), i.e. the controllable force is a damper to
the sky, u = c_sky x2', on top of the damper's own viscous cs v, with
c_sky = 2 zeta sqrt(ks m2) for a body damping ratio zeta (default 0.6: 3036 N s/m for
Table 4.5). For tau > 0 the gain must be certified by the delay-dependent LMI
(controllers.delay.lmi_stable, Fridman's descriptor/Jensen criterion) at safety * tau
(default 1.25 tau); if it is not, c_sky is reduced by bisection until it is. The exact delay
margin (controllers.delay.exact_margin) is reported by `rig design delay-margin`. Controller
II is the same design with tau = 0 (no ring buffer, certified for tau = 0 only).
(Cancelling the viscous term as well, K = (0, 0, c_sky, -cs), rides slightly better with an
ideal actuator but leaves controller II with a wheel-hop crossing at 1-3 ms of lag.)
Alternatives kept for comparison: ``lqr_reference`` (the LQR of a skyhook-weighted ride cost:
it cancels most of the suspension spring, which a semi-active damper cannot do, and does
much worse through an MR damper) and controllers.delay.lmi_design (the chapter's feasp step:
some K certified for tau, with no regard to ride comfort).

Reaching law: the chapter's alpha = 0.15 N and phi = 1 N s (inside the boundary layer the
linear rate is beta + alpha/phi); the designed beta is 1 /s (DESIGN_BETA), the chapter's 34 /s
is kept in the chapter preset. beta does not affect controller I's
loop (its reaching mode is decoupled) but sets controller II's: for the designed K its exact
margin is 33 ms at beta = 34 /s (46 ms at 20 /s), against 130 ms for controller I.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from dataclasses import replace as dc_replace

import numpy as np

from controllers.discrete import zoh
from controllers.models import quarter_car
from controllers.params import BinghamParams, QuarterCarParams, current_name

CHAPTER_G = (14.28, -1.25, 0.0, -35.6)
CHAPTER_K = (-198.14, 182.06, 19.87, -3.67)
CHAPTER_ALPHA = 0.15
CHAPTER_BETA = 34.0
DEFAULT_TAU = 0.028
"""The MR damper's measured lag bound (Table 4.4: <= 28 ms) [s]."""


@dataclass(frozen=True)
class SMCGains:
    """Gains of eq. 4.35-4.38. G, K: 1x4 (tuples); alpha [N]; beta [1/s]; phi boundary
    layer (units of s); tau [s] the lag K was designed for; source 'chapter' or 'designed';
    info: design figures (margins, kappa, ...)."""

    G: tuple[float, float, float, float]
    K: tuple[float, float, float, float]
    alpha: float = CHAPTER_ALPHA
    beta: float = CHAPTER_BETA
    phi: float = 1.0
    tau: float = DEFAULT_TAU
    source: str = "designed"
    info: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for name in ("G", "K"):
            vec = getattr(self, name)
            if len(tuple(vec)) != 4 or not all(math.isfinite(float(v)) for v in vec):
                raise ValueError(f"SMC {name} must be 4 finite numbers, got {vec!r}")
            object.__setattr__(self, name, tuple(float(v) for v in vec))
        if not (math.isfinite(self.alpha) and self.alpha >= 0):
            raise ValueError(f"SMC alpha must be >= 0 N, got {self.alpha!r}")
        if not (math.isfinite(self.beta) and self.beta > 0):
            raise ValueError(f"SMC beta must be > 0 1/s, got {self.beta!r}")
        if not (math.isfinite(self.phi) and self.phi > 0):
            raise ValueError(f"SMC phi (boundary layer) must be > 0, got {self.phi!r}")
        if not (math.isfinite(self.tau) and self.tau >= 0):
            raise ValueError(f"SMC tau must be >= 0 s, got {self.tau!r}")

    def replace(self, **changes) -> SMCGains:
        """A copy with the given fields changed; None values are ignored."""
        changes = {k: v for k, v in changes.items() if v is not None}
        return dc_replace(self, **changes) if changes else self

    def as_dict(self) -> dict:
        d = asdict(self)
        d["G"], d["K"] = list(self.G), list(self.K)
        return d


def surface_terms(gains: SMCGains, params: QuarterCarParams | None, cs: float) -> dict:
    """GB, GE and h = G (A + B K) for the quarter car (eq. 4.34) with viscous cs [N s/m].
    ValueError when GB is (numerically) zero: eq. 4.38 needs (GB)^-1."""
    m = quarter_car(params, cs=cs)
    G = np.array(gains.G)
    K = np.array(gains.K)
    gb = float(G @ m.B[:, 0])
    if abs(gb) < 1e-9:
        raise ValueError(f"SMC surface G gives GB = {gb:.3g}: eq. 4.38 needs GB invertible")
    return {"GB": gb, "GE": float(G @ m.E[:, 0]), "h": G @ (m.A + m.B @ K[None, :])}


def predictor_terms(params: QuarterCarParams | None, cs: float, dt: float, n: int,
                    rows: Sequence[Sequence[float]]) -> list[dict]:
    """Weights of the discrete state predictor over n samples of dt [s], per output row c.

    With the plant x' = A x + B u(t - tau) + E w and tau = n dt, the forces u_{k-n} ..
    u_{k-1} are already in flight at sample k, and (ZOH, w held at w_k)

        x(t_k + tau) = Phi^n x_k + sum_{j=0}^{n-1} Phi^{n-1-j} Gu u_{k-n+j} + sum_{j<n} Phi^j Gw w_k

    with Phi = e^{A dt}, Gu, Gw the ZOH input matrices. For each row c this returns
    {"x": c Phi^n (4 floats), "u": [c Phi^{n-1-j} Gu for j = 0..n-1] (oldest first),
    "w": c sum Phi^j Gw, "wdot": c sum_j Phi^{n-1-j} Gw (j + 1/2) dt, the weight of the post
    velocity when the road is taken as a ramp over the horizon instead of held}. This is the exact form of eq. 4.35's integral term: to first order
    in tau (e^{A xi} ~ I) c = G gives G x + GB sum u_j dt, the chapter's s.
    """
    m = quarter_car(params, cs=cs)
    size = m.A.shape[0]
    phi, gam = zoh(m.A, np.hstack([m.B[:, :1], m.E[:, :1]]), dt)
    gu, gw = gam[:, 0], gam[:, 1]
    powers = [np.eye(size)]
    for _ in range(n):
        powers.append(phi @ powers[-1])
    out = []
    for row in rows:
        c = np.asarray(row, float)
        out.append({
            "x": tuple(float(v) for v in c @ powers[n]),
            "u": tuple(float(c @ powers[n - 1 - j] @ gu) for j in range(n)),
            "w": float(sum(c @ powers[j] @ gw for j in range(n))) if n else 0.0,
            "wdot": float(sum(c @ powers[n - 1 - j] @ gw * (j + 0.5) * dt for j in range(n))) if n else 0.0,
        })
    return out


def chapter_gains(tau: float = DEFAULT_TAU) -> SMCGains:
    """The chapter's printed gains (4.4.3): G, K, alpha 0.15, beta 34; phi = 1."""
    return SMCGains(G=CHAPTER_G, K=CHAPTER_K, alpha=CHAPTER_ALPHA, beta=CHAPTER_BETA, phi=1.0, tau=tau, source="chapter")


def designed_surface(params: QuarterCarParams | None = None) -> tuple[float, float, float, float]:
    """G = (0, 0, -m2, 0): GB = 1, GE = 0 (module docstring)."""
    p = params or QuarterCarParams()
    return (0.0, 0.0, -p.m2, 0.0)


def lqr_reference(
    params: QuarterCarParams | None = None,
    cs: float = 400.0,
    q_sky: float = 400.0,
    q_def: float = 0.0,
    q_tyre: float = 0.0,
    r: float = 1e-6,
) -> np.ndarray:
    """K_ref (1x4) of the skyhook-like ride cost (module docstring), eq. 4.28-4.29 form,
    in the u = K x convention of eq. 4.38 (K = -Kc)."""
    import control

    m = quarter_car(params, cs=cs)
    A, B = m.A, m.B
    acc = np.concatenate([A[2], B[2]])  # x2'' = A[2] x + B[2] u
    sky = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    dfl = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    tyre = np.array([1.0, -1.0, 0.0, 0.0, 0.0])  # x1 - x0 with x0 = 0
    W = np.outer(acc, acc) + q_sky * np.outer(sky, sky) + q_def * np.outer(dfl, dfl) + q_tyre * np.outer(tyre, tyre)
    W[4, 4] += r
    Q, N, R = W[:4, :4], W[:4, 4:], W[4:, 4:]
    Kc, _, _ = control.lqr(A, B, Q, R, N)
    return -np.asarray(Kc, dtype=float)[0]


DESIGN_BETA = 1.0
"""Designed reaching rate beta [1/s]. Through the MR damper the clip keeps s off zero most of
the time; a fast reaching law (the chapter's 34 /s) then acts on a lagged s and makes
controller II ride worse than passive (measured: -6 to -12 % RMS body acceleration on the
4.4.3.2 road at 28 ms). 1 /s holds s near zero without fighting the lag."""


@functools.lru_cache(maxsize=64)
def _design_cached(params: QuarterCarParams, cs: float, tau: float, beta: float, safety: float,
                   zeta: float) -> SMCGains:
    from controllers import delay

    m = quarter_car(params, cs=cs)
    c_ref = 2.0 * zeta * math.sqrt(params.ks * params.m2)
    k_of = lambda c: np.array([0.0, 0.0, c, 0.0])  # noqa: E731
    c_sky = c_ref
    info: dict = {"method": "skyhook-lmi", "zeta": zeta, "c_sky_ref": c_ref}
    if tau > 0:
        tau_cert = safety * tau
        if not delay.lmi_stable(m.A, m.B, k_of(c_ref), tau_cert):
            lo, hi = 0.0, c_ref
            for _ in range(14):
                mid = 0.5 * (lo + hi)
                if delay.lmi_stable(m.A, m.B, k_of(mid), tau_cert):
                    lo = mid
                else:
                    hi = mid
            if lo == 0.0:
                raise ValueError(f"no skyhook gain is LMI-certified for tau = {tau_cert:.4g} s")
            c_sky = lo
        info["tau_certified_s"] = tau_cert
    info["c_sky"] = c_sky
    return SMCGains(G=designed_surface(params), K=tuple(k_of(c_sky)), beta=beta, tau=tau, source="designed", info=info)


def design_smc(
    params: QuarterCarParams | None = None,
    damper: BinghamParams | float | None = None,
    tau: float = DEFAULT_TAU,
    beta: float = DESIGN_BETA,
    safety: float = 1.25,
    zeta: float = 0.6,
) -> SMCGains:
    """Designed gains for the lag tau [s] (module docstring, method 'skyhook-lmi').

    damper: BinghamParams (its cs is part of A) or cs [N s/m] directly; default the
    automotive preset. safety: the LMI must certify safety*tau. zeta: body damping ratio of
    the skyhook reference. Cached per arguments.
    """
    from controllers.params import DAMPER_PRESETS, DEFAULT_DAMPER

    if damper is None:
        cs = DAMPER_PRESETS[DEFAULT_DAMPER].cs
    elif isinstance(damper, BinghamParams):
        cs = damper.cs
    else:
        cs = float(damper)
    if not (math.isfinite(tau) and tau >= 0):
        raise ValueError(f"design tau must be >= 0 s, got {tau!r}")
    if not safety >= 1.0:
        raise ValueError(f"design safety factor must be >= 1, got {safety!r}")
    if not (math.isfinite(zeta) and zeta > 0):
        raise ValueError(f"design zeta must be > 0, got {zeta!r}")
    return _design_cached(params or QuarterCarParams(), float(cs), float(tau), float(beta), float(safety), float(zeta))


def resolve_gains(gains, tau: float, params: QuarterCarParams | None, damper: BinghamParams,
                  zeta: float | None = None) -> SMCGains:
    """'designed' -> design_smc(...) for tau (and zeta, default 0.6); 'chapter' -> chapter_gains(tau)
    (the deprecated name 'seed' too, with a warning); SMCGains as is."""
    if isinstance(gains, SMCGains):
        return gains
    if gains == "designed":
        return design_smc(params, damper, tau) if zeta is None else design_smc(params, damper, tau, zeta=zeta)
    if isinstance(gains, str) and current_name(gains) == "chapter":
        return chapter_gains(tau)
    raise ValueError(f"SMC gains must be 'designed', 'chapter' or SMCGains, got {gains!r}")
