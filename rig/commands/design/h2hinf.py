"""`rig design h2hinf`: half-car active suspension, H-inf, H2 and the mixed H2/H-inf schemes I
and II by LMI (section 4.5); prints the table of norms next to the chapter's and writes the
amplitude-frequency plots (cf. Figures 4.31-4.34) as PNG."""
from __future__ import annotations

import argparse
import time

import numpy as np

from rig.commands import CommandSpec
from rig.commands.design._studies_common import out_dir, pct, progress, report
from rig.errors import ConfigError

NAMES = {"hinf": "H-inf (ass1)", "h2": "H2 (ass2)", "scheme1": "mixed I (ass3)", "scheme2": "mixed II (ass4)",
         "scheme1_dil": "mixed I, dilated", "scheme2_dil": "mixed II, dilated"}
SCHEMES = ("hinf", "h2", "scheme1", "scheme2")


HELP = "half-car mixed H2/H-inf active suspension by LMI (section 4.5)"
DESCRIPTION = ("12-state half car with servo valves (eq. 4.45-4.48), uncertainty weight Ws (4.49), "
               "W11, W12, Sz, Sw; H-inf alone, H2 alone and the mixed schemes I and II solved as LMIs "
               "(cvxpy + Clarabel), each checked by eigenvalues and by the closed-loop norms. "
               "Takes a few minutes (one SDP of ~1000 variables per scheme).")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0,
                   help="accepted for a uniform interface; the study is deterministic (default 0)")
    p.add_argument("--schemes", default="hinf,h2,scheme1,scheme2",
                   help="comma list of hinf, h2, scheme1, scheme2 (default all)")
    p.add_argument("--gamma0", type=float, default=0.7, help="scheme I bound on ||Tqp||_inf (the chapter's 0.7)")
    p.add_argument("--servo-hz", type=float, default=15.0, help="servo-valve natural frequency [Hz] (our choice, 15)")
    p.add_argument("--dilated-eps", type=float, default=None, metavar="EPS",
                   help="also solve schemes I and II by the multi-Lyapunov dilated LMIs (one Lyapunov matrix "
                        "per channel, shared slack) at this eps, e.g. 0.01; ~7 min per scheme (default off)")
    p.add_argument("--weights", choices=("printed", "squares"), default="printed",
                   help="how Sz and Sw enter: printed (default) multiplies by them as eq. 4.50 prints; squares "
                        "takes them as weights on squared signals (sqrt(Sz), sqrt(Sw)), which brings the norms "
                        "near the chapter's")
    p.add_argument("--json", action="store_true", help="print the table as one JSON object")
    p.add_argument("--out", metavar="DIR", default=None, help="write h2hinf_*.png and h2hinf.json into DIR")
    p.set_defaults(func=run)


COMMAND = CommandSpec("h2hinf", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    from controllers.design import h2hinf as hh  # heavy: imported on use, keeps `rig` start-up fast
    schemes = tuple(s.strip() for s in args.schemes.split(",") if s.strip())
    bad = [s for s in schemes if s not in SCHEMES]
    if bad or not schemes:
        raise ConfigError(f"--schemes: unknown {', '.join(bad) or '(empty)'}; known: {', '.join(SCHEMES)}")
    if args.dilated_eps is not None and not (0 < args.dilated_eps < 10):
        raise ConfigError("--dilated-eps must be in (0, 10)")
    if not (0 < args.gamma0 < 100):
        raise ConfigError("--gamma0 must be in (0, 100)")
    if not (1.0 <= args.servo_hz <= 200.0):
        raise ConfigError("--servo-hz must be in 1..200 Hz")
    out = out_dir(args.out)
    say = progress("h2hinf")
    t0 = time.monotonic()
    try:
        result = hh.study(servo=hh.ServoValve(f_hz=args.servo_hz), schemes=schemes, progress=say,
                          gamma0=args.gamma0, dilated_eps=args.dilated_eps, reading=args.weights)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    results = result.pop("_results")
    plant = result.pop("_plant")
    say(f"done in {time.monotonic() - t0:.0f} s")
    result["seed"] = args.seed
    if out:
        result["plots"] = plots(plant, results, out)
    return report(result, "h2hinf", out, result.get("plots", ()), say, args.json, format_table)


TABLE_NOTE = ("(ours | chapter, diff). ||Tqp||, ||Tzw||: achieved by the recovered controller; LMI bounds: the "
              "certified ones. LMI margin: min eigenvalue margin of the solved LMIs (> 0: satisfied); CL margin: "
              "the plain inequalities rebuilt in closed-loop coordinates (each channel's own Lyapunov "
              "matrix for the dilated rows), relative. Common rows: one shared Lyapunov pair.")
"""The footnote under the H2/Hinf table."""


def format_table(r: dict) -> str:
    lines = [(f"Half car, mixed H2/H-inf by LMI: generalised plant order {r['plant_order']}, servo valve "
              f"{r['servo']['f_hz']:g} Hz / zeta {r['servo']['zeta']:g} / {r['servo']['gain_n_per_a']:g} N/A, "
              f"Sz and Sw {'as printed (eq. 4.50)' if r.get('weights', 'printed') == 'printed' else 'on squares (sqrt(Sz), sqrt(Sw))'}"),
             f"passive car: ||T zbar wbar||_2 = {r['passive']['Tzw_2']:.4f}"
             + ("" if "Tzw_2_by_input" not in r["passive"] else " (per input: " + ", ".join(
                 f"{k} {v:.3f}" for k, v in r["passive"]["Tzw_2_by_input"].items()) + ")"),
             (f"{'design':<18} {'||Tqp||_inf':>22} {'||Tzw||_2':>22} {'joint ||.||_inf':>16} "
              f"{'LMI bounds inf/2':>18} {'LMI margin':>11} {'CL margin':>10}")]
    for s, row in r["rows"].items():
        printed = row.get("chapter") or {}
        sq, sz = printed.get("Tqp_inf"), printed.get("Tzw_2")
        bh = "-" if row["bound_hinf"] is None else f"{row['bound_hinf']:.3f}"
        b2 = "-" if row["bound_h2"] is None else f"{row['bound_h2']:.3f}"
        lines.append(
            f"{NAMES[s]:<18} {row['Tqp_inf']:>7.4f} | {f'{sq:.3f}' if sq else '-':<5} {pct(row['Tqp_inf'], sq):>5} "
            f"{row['Tzw_2']:>7.4f} | {f'{sz:.3f}' if sz else '-':<5} {pct(row['Tzw_2'], sz):>5} "
            f"{row['Tall_inf']:>16.4f} {bh + ' / ' + b2:>18} {row['lmi_margin_min']:>11.2e} "
            f"{row['closed_loop_margin_min']:>10.2e}")
    lines += solver_notes(r["rows"])
    for s, row in r["rows"].items():
        if row.get("relaxed"):
            lines.append(f"{NAMES[s]}: {row['relaxed']}")
    lines.append(TABLE_NOTE)
    return "\n".join(lines)


def solver_notes(rows: dict) -> list[str]:
    """What a solver status other than 'optimal' means for each row, and what to try."""
    out = []
    for s, row in rows.items():
        status = row.get("status", "optimal")
        if status == "optimal":
            continue
        lmi, cl = row.get("lmi_margin_min"), row.get("closed_loop_margin_min")
        verified = lmi is not None and cl is not None and lmi > 0 and cl > 0
        if status == "optimal_inaccurate":
            what = ("Clarabel met only its reduced tolerances (status optimal_inaccurate): the LMI optimum "
                    "is known to a few digits, not to full accuracy. ")
        else:
            what = f"solver status {status}. "
        if verified:
            what += ("The controller is still certified: the solved LMIs hold (LMI margin > 0) and its own "
                     "closed loop satisfies them (CL margin > 0), so its achieved norms above are exact; only "
                     "the optimality of the bound is uncertain in the last digits.")
        else:
            what += ("The controller is NOT certified (a margin above is <= 0): do not use its bounds; its "
                     "achieved norms are still computed from the closed loop. Try --weights squares (better "
                     "scaled), a looser --gamma0 for scheme I, or --dilated-eps 0.01.")
        out.append(f"{NAMES[s]}: {what}")
    return out


def plots(plant, results: dict, out) -> list[str]:
    """Amplitude-frequency plots from the front road velocity (cf. Figures 4.31-4.34)."""
    import matplotlib

    matplotlib.use("Agg")
    import control
    import matplotlib.pyplot as plt

    m = plant.model
    f = np.logspace(-1, 1.7, 300)
    s = 2j * np.pi * f
    # passive car: road velocity x0f' -> z (unweighted)
    pas = control.ss(m["A0"], m["Bw0"][:, 0:1], m["Cz0"], m["Dzw0"][:, 0:1])
    outputs = [(0, "body acceleration x2'' [m/s^2 per m/s]", "h2hinf_fig4_31_accel.png"),
               (1, "pitch acceleration theta'' [rad/s^2 per m/s]", "h2hinf_fig4_32_pitch.png"),
               (2, "front deflection [m per m/s]", "h2hinf_fig4_33_defl_front.png"),
               (3, "rear deflection [m per m/s]", "h2hinf_fig4_34_defl_rear.png")]
    # closed loop from the unweighted front road velocity to the unweighted z
    car = control.ss(m["A"], np.hstack([m["Bu"], m["Bw"][:, 0:1]]), np.vstack([m["Cz"], m["Cy"]]),
                     np.vstack([np.hstack([np.zeros((6, 2)), m["Dzw"][:, 0:1]]), np.zeros((4, 3))]))
    loops = {}
    for name, res in results.items():
        Kp = plant.physical_controller(res.K)
        loops[name] = car.lft(Kp, nu=2, ny=4)
    paths = []
    for idx, label, fname in outputs:
        fig, ax = plt.subplots(figsize=(7, 4.2))
        ax.loglog(f, np.abs(np.asarray(pas[idx, 0](s))).ravel(), "k:", label="passive")
        for name, CL in loops.items():
            ax.loglog(f, np.abs(np.asarray(CL[idx, 0](s))).ravel(), label=NAMES[name])
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(label)
        ax.set_title("front road velocity input")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = out / fname
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(str(p))
    return paths
