"""`rig design delay-margin`: exact and LMI delay margins of the SMC loops (eq. 4.35-4.43)
for the quarter car of Table 4.5, compared with the chapter's critical lag of 32 ms."""
from __future__ import annotations

import argparse
import math
import sys

from controllers.params import current_name
from rig.commands import CommandSpec
from rig.errors import ConfigError
from rig.output import print_result

CHAPTER_CRITICAL_LAG_S = 0.032
LMI_CAP_S = 10.0

DESCRIPTION = """\
Delay margins of the closed loop that the SMC law of eq. 4.35-4.38 makes with the quarter car
of eq. 4.34 (Table 4.5; --damper picks the viscous cs in A), for the gains in use.

Linearisation: inside the boundary layer sat(s/phi) = s/phi, so the reaching law is
s' = -beta_eff s with beta_eff = beta + alpha/phi; ideal force actuator (no semi-active clip,
no current limits); road input w = 0 (it does not change stability).
  controller I, --predictor exact (the law's default): the law acts on the state predicted
    tau ahead over its ring buffer (controllers.laws.smc); with the window equal to the plant
    lag the loop is delay-free, x' = (A + B K) x, reaching mode decoupled: the exact margin
    is infinite (null) when A + B K is Hurwitz, and the LMI certifies every lag (null).
    mismatch_margin_s: the largest plant lag the law takes with its window fixed at --tau
    (the lag identified on the bench), from a(jw) - b(jw) e^{-jw tau_p} = 0
    (controllers.delay.predictor_mismatch_margin); mismatch_lower_s the smallest.
  controller I, --predictor integral (eq. 4.35 as printed, ring buffer over the last tau s,
    equal to the plant lag): the loop's characteristic function factors into (lambda + beta_eff)/lambda * (1 - K (lambda I - A)^-1 B
    e^{-lambda tau}); the reaching mode is decoupled and the analysed loop is
    x' = A x + B K x(t - tau). The margin assumes the window follows the plant lag (the law
    is given the identified lag); a window fixed at --tau with a different plant lag is a
    different loop, not analysed here. --tau sets the lag K is LMI-certified for (x1.25).
  controller II (no ring buffer): state [x, s], s' = GB u(t - tau) - GB K x,
    u = K x - (beta_eff/GB) s, i.e. x' = A0 x + b k x(t - tau) with b = [B; GB],
    k = [K, -beta_eff/GB].
exact_margin_s: smallest lag at which a root crosses the imaginary axis
(|T(jw)| = 1, tau = arg T(jw)/w); lmi_margin_s: largest lag that Fridman's descriptor/Jensen
LMI certifies (cvxpy + Clarabel, bisection), a lower bound. null = infinite or infeasible.
"""


HELP = "exact and LMI delay margins of controller I / II"


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", choices=("I", "II"), default="I", help="controller I (lag-compensated) or II (tau = 0); default I")
    p.add_argument("--tau", type=float, default=0.028,
                   help="lag [s] controller I is designed for (ring-buffer window, LMI certification); "
                        "for II only the lag at which stability is reported (II is designed with tau = 0). Default 0.028")
    p.add_argument("--gains", type=current_name, choices=("designed", "chapter"), default="designed",
                   help="designed gains or the chapter's printed ones (`chapter`); default designed")
    p.add_argument("--predictor", choices=("exact", "integral"), default="exact",
                   help="controller I's lag compensation: exact state predictor (the law's default) or "
                        "eq. 4.35's first-order integral; default exact")
    p.add_argument("--damper", type=current_name, default="chapter", help="damper preset for cs in A: chapter (Table 4.5, default: this study reproduces the chapter, whose damper it is; `rig run` defaults to automotive, the virtual plant's) or automotive")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


COMMAND = CommandSpec("delay-margin", HELP, _arguments, DESCRIPTION, argparse.RawDescriptionHelpFormatter)


def _num(x):
    return None if x is None or not math.isfinite(x) else float(x)


def compute(controller: str, tau: float, gains: str, damper: str, predictor: str = "exact") -> dict:
    """The JSON-able result of the command."""
    import numpy as np

    from controllers import delay
    from controllers.params import damper_preset
    from controllers.smc_design import chapter_gains, design_smc

    if not (math.isfinite(tau) and 0.0 <= tau <= 1.0):
        raise ConfigError(f"--tau must be between 0 and 1 s, got {tau}")
    try:
        d = damper_preset(damper)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    design_tau = tau if controller == "I" else 0.0
    try:
        g = design_smc(damper=d, tau=design_tau) if gains == "designed" else chapter_gains(design_tau)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    A0, b, k = delay.smc_loop(g, cs=d.cs, controller=controller, predictor=predictor)
    ex = delay.exact_margin(A0, b, k)
    lmi = delay.lmi_margin(A0, np.asarray(b).reshape(-1, 1), k, h_max=LMI_CAP_S)
    lmi_capped = lmi is not None and lmi >= LMI_CAP_S
    beta_eff = g.beta + g.alpha / g.phi
    mismatch = None
    if controller == "I" and predictor == "exact" and design_tau > 0:
        mismatch = delay.predictor_mismatch_margin(g, design_tau, cs=d.cs)
    out = {
        "controller": controller,
        "gains": gains,
        "damper": damper,
        "cs_ns_per_m": d.cs,
        "design_tau_s": design_tau,
        "exact_margin_s": _num(ex.tau),
        "exact_crossing_rad_s": _num(ex.omega),
        "stable_without_lag": ex.stable_at_zero,
        "lmi_margin_s": None if (lmi is None or lmi_capped) else float(lmi),
        "lmi_note": (f"certified up to the {LMI_CAP_S:g} s cap: treated as infinite" if lmi_capped
                     else ("infeasible at zero lag" if lmi is None else "Fridman descriptor + Jensen LMI, bisection")),
        "chapter_critical_lag_s": CHAPTER_CRITICAL_LAG_S,
        "stable_at_tau": bool(ex.stable_at_zero and tau < ex.tau),
        "tau_s": tau,
        "G": list(g.G), "K": list(g.K), "alpha": g.alpha, "beta": g.beta, "phi": g.phi, "beta_eff": beta_eff,
        "predictor": predictor if controller == "I" else None,
        "mismatch_margin_s": _num(mismatch.upper) if mismatch else None,
        "mismatch_lower_s": mismatch.lower if mismatch else None,
        "loop": ("[x, s]' = A0 [x, s] + b k [x, s](t - tau)" if controller == "II"
                 else ("x' = (A + B K) x (delay-free with the predictor)" if predictor == "exact"
                       else "x' = A x + B K x(t - tau)")),
    }
    return out


def _fmt(x) -> str:
    return "inf" if x is None else f"{1000 * x:.1f} ms"


def run(args) -> int:
    print(f"delay-margin: controller {args.controller}, {args.gains} gains, damper {args.damper} ...",
          file=sys.stderr, flush=True)
    out = compute(args.controller, args.tau, args.gains, args.damper, args.predictor)
    return print_result(out, args.json, format_text)


def format_text(out: dict) -> str:
    lines = [
        f"controller {out['controller']} ({out['gains']} gains, damper {out['damper']}, cs {out['cs_ns_per_m']:g} N s/m)",
        f"  G = {out['G']}, K = {[round(v, 2) for v in out['K']]}, beta_eff = {out['beta_eff']:.3g} 1/s",
        f"  loop: {out['loop']}",
        f"  exact delay margin : {_fmt(out['exact_margin_s'])}"
        + (f" (crossing at {out['exact_crossing_rad_s']:.1f} rad/s)" if out["exact_crossing_rad_s"] else ""),
        f"  LMI critical lag   : {_fmt(out['lmi_margin_s']) if out['lmi_margin_s'] is not None else 'null'} ({out['lmi_note']})",
    ]
    if out["mismatch_margin_s"] is not None:
        lines.append(f"  window fixed at {1000 * out['tau_s']:.1f} ms: stable for plant lags "
                     f"{1000 * out['mismatch_lower_s']:.1f} to {_fmt(out['mismatch_margin_s'])}")
    lines.append(f"  chapter crit. lag  : {1000 * CHAPTER_CRITICAL_LAG_S:.0f} ms")
    lines.append(f"  stable at {1000 * out['tau_s']:.1f} ms: {'yes' if out['stable_at_tau'] else 'no'}")
    return "\n".join(lines)
