"""`rig design reduce`: full-car H-inf output feedback (section 4.6, eq. 4.61-4.63) and the
reduction of its 20th-order controller to orders 5-10 by optimal Hankel-norm approximation,
balanced truncation and modal truncation (Tables 4.10, 4.11; Figures 4.40-4.44 as PNG)."""
from __future__ import annotations

import argparse

import numpy as np

from rig.commands import CommandSpec
from rig.commands.design._studies_common import out_dir, pct, progress, report
from rig.errors import ConfigError

METHOD_NAMES = {"ohnr": "OHNR", "bt": "BT", "mt": "MT"}


HELP = "full-car H-inf controller and its order reduction (section 4.6, Tables 4.10-4.11)"
DESCRIPTION = ("Design the H-inf output-feedback controller of the 7-DOF car (Table 4.12, weights "
               "W1, W2, Sz, Sw of 4.6.2), reduce it to orders 5-10 by OHNR (Glover), BT and MT, "
               "and print Tables 4.10 and 4.11 next to the chapter's.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0,
                   help="accepted for a uniform interface; the study is deterministic (default 0)")
    p.add_argument("--orders", default="5-10", help="reduced orders, e.g. 5-10 or 6,8 (default 5-10)")
    p.add_argument("--noise", type=float, nargs=3, default=None, metavar=("ACC", "ROLL", "PITCH"),
                   help="sensor noise weights per unit w_bar [m/s^2, rad/s, rad/s] "
                        "(default controllers.design.fullcar_hinf.NOISE: 0.01 0.001 0.001)")
    p.add_argument("--json", action="store_true", help="print the tables as one JSON object")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="write reduce_fig4_40..44 PNGs and reduce.json into DIR")
    p.set_defaults(func=run)


COMMAND = CommandSpec("reduce", HELP, _arguments, DESCRIPTION)


def parse_orders(text: str) -> list[int]:
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            orders = list(range(hi, lo - 1, -1))
        else:
            orders = sorted({int(v) for v in text.split(",")}, reverse=True)
    except ValueError:
        raise ConfigError(f"--orders must look like 5-10 or 6,8, got {text!r}") from None
    if not orders or min(orders) < 1 or max(orders) > 19:
        raise ConfigError("--orders must lie in 1..19 (the full controller has order 20)")
    return orders


def run(args) -> int:
    from controllers.design import fullcar_hinf as fh  # heavy: imported on use, keeps `rig` start-up fast
    orders = parse_orders(args.orders)
    if args.noise is None:
        args.noise = list(fh.NOISE)
    if any(not (v > 0) for v in args.noise):
        raise ConfigError("--noise weights must be > 0 (the H-inf problem needs D21 of full row rank)")
    out = out_dir(args.out)
    say = progress("reduce")
    say("H-inf synthesis (gamma bisection, each gamma checked by the closed-loop norm)")
    design = fh.design_fullcar_hinf(noise=tuple(args.noise))
    say(f"gamma {design.gamma:.4f}, controller order {design.K.nstates}")
    tables = fh.reduction_tables(design, orders=orders, progress=say)
    reduced = tables.pop("reduced")
    result = summarize(tables, orders)
    result["noise"] = list(args.noise)
    if out:
        result["plots"] = plots(design, reduced, orders, out)
    return report(result, "reduce", out, result.get("plots", ()), say, args.json, format_tables)


def summarize(t: dict, orders: list[int]) -> dict:
    from controllers.design import fullcar_hinf as fh  # heavy: imported on use, keeps `rig` start-up fast
    rows = t["rows"]
    ranking = {}
    for k in orders:
        by_h = sorted(rows, key=lambda m: rows[m][k]["lambda"])
        by_inf = sorted(rows, key=lambda m: rows[m][k]["beta"])
        ranking[k] = {"by_hankel_error": by_h, "by_hinf_error": by_inf}
    table_4_10 = {m: {k: rows[m][k] for k in orders} for m in rows}
    t411 = {}
    if 8 in orders:
        t411 = {m: {"E8_hankel": rows[m][8]["lambda"], "E8_hinf": rows[m][8]["beta"],
                    "T8_hinf": rows[m][8]["gamma"],
                    "chapter": dict(zip(("E8_hankel", "E8_hinf", "T8_hinf"), fh.CHAPTER_TABLE_4_11[m]))}
                for m in rows}
    return {
        "full_order": {"order": t["K_order"], "K_hankel": t["K_hankel"], "K_hinf": t["K_hinf"],
                       "gamma_20": t["gamma_20"], "eta_20": t["eta_20"], "K_stable": t["K_stable"],
                       "hinfsyn_check": t["hinfsyn_check"],
                       "chapter": {"K_hankel": 360.4 / 0.048, "K_hinf": 438.1 / 0.031,
                                "gamma_20": 0.8503 / 1.031, "eta_20": 83796 / 1.346}},
        "hankel_singular_values": t["hsv"],
        "table_4_10": table_4_10,
        "chapter_table_4_10": {k: dict(zip(("lambda", "lambda_rel", "beta", "beta_rel", "gamma", "gamma_rel",
                                         "eta", "eta_rel"), v)) for k, v in fh.CHAPTER_TABLE_4_10.items()},
        "table_4_11": t411,
        "ranking": ranking,
        "ohnr_best_at_8": bool(8 in orders and ranking[8]["by_hankel_error"][0] == "ohnr"
                               and ranking[8]["by_hinf_error"][0] == "ohnr"),
    }


def format_tables(r: dict) -> str:
    f = r["full_order"]
    s = f["chapter"]
    lines = [f"Full-order H-inf controller: order {f['order']} (chapter 20), stable {f['K_stable']}",
             (f"  ||K||_H {f['K_hankel']:.1f} (chapter ~{s['K_hankel']:.0f})  ||K||_inf {f['K_hinf']:.1f} "
              f"(chapter ~{s['K_hinf']:.0f})  gamma_20 = ||T zbar wbar||_inf {f['gamma_20']:.4f} (chapter ~{s['gamma_20']:.4f})"
              f"  eta_20 = ||T zw||_inf {f['eta_20']:.0f} (chapter ~{s['eta_20']:.0f})"),
             f"  python-control hinfsyn on the same plant: {_hinfsyn_line(f['hinfsyn_check'])}",
             "  Hankel singular values: " + " ".join(f"{v:.4g}" for v in r["hankel_singular_values"]),
             "",
             ("Table 4.10  reduced controllers (ours | chapter's OHNR). lambda = ||E_i||_H, beta = ||E_i||_inf, "
              "gamma_i weighted loop, eta_i unweighted loop")]
    printed = r["chapter_table_4_10"]
    for m, rows in r["table_4_10"].items():
        lines.append(f"  {METHOD_NAMES[m]}")
        lines.append(f"  {'i':>3} {'lambda':>17} {'lam/||K||H':>13} {'beta':>17} {'beta/||K||inf':>14} "
                     f"{'gamma_i':>17} {'(g-g20)/g20':>14} {'eta_i':>17} {'(e-e20)/e20':>14}")
        for k, row in rows.items():
            sd = printed.get(k) if m == "ohnr" else None

            def cell(key, fmt, rel=False, row=row, sd=sd):
                o = row[key]
                o_s = ("unstable" if not np.isfinite(o) else (f"{100 * o:.1f}%" if rel else fmt.format(o)))
                if sd is None:
                    return f"{o_s:>8} | {'':<6}"
                sv = sd[key]
                return f"{o_s:>8} | {(f'{100 * sv:.1f}%' if rel else fmt.format(sv)):<6}"
            lines.append(f"  {k:>3} {cell('lambda', '{:.1f}')} {cell('lambda_rel', '', True):>13} "
                         f"{cell('beta', '{:.1f}')} {cell('beta_rel', '', True):>14} {cell('gamma', '{:.4f}')} "
                         f"{cell('gamma_rel', '', True):>14} {cell('eta', '{:.0f}')} {cell('eta_rel', '', True):>14}")
    if r["table_4_11"]:
        lines += ["", "Table 4.11  order 8 by method (ours | chapter, diff)",
                  f"  {'method':<6} {'||E8||_H':>26} {'||E8||_inf':>26} {'||T8 zbar wbar||_inf':>26}"]
        for m, row in r["table_4_11"].items():
            sd = row["chapter"]
            lines.append(f"  {METHOD_NAMES[m]:<6} " + " ".join(
                f"{row[k]:>9.4g} | {sd[k]:<8.5g} {pct(row[k], sd[k]):>5}" for k in ("E8_hankel", "E8_hinf", "T8_hinf")))
        rk = r["ranking"][8]
        lines.append(f"  ranking at order 8 by ||E8||_H: {' < '.join(METHOD_NAMES[m] for m in rk['by_hankel_error'])}; "
                     f"by ||E8||_inf: {' < '.join(METHOD_NAMES[m] for m in rk['by_hinf_error'])} "
                     f"(chapter: OHNR < BT < MT on both)")
    lines += mt_note(r)
    return "\n".join(lines)


def mt_note(r: dict) -> list[str]:
    """Why the MT rows are the same at every order (when they are), and the cross-check."""
    mt = r["table_4_10"].get("mt") or {}
    vals = {(round(row["lambda"], 6), round(row["beta"], 6)) for row in mt.values()}
    if len(mt) < 2 or len(vals) != 1:
        return []
    note = ("MT note: the MT rows are the same for every order. Modal truncation keeps the slowest modes; "
            "when a fast mode carries much of the controller's gain (for the default design a real mode near "
            "21 rad/s, the 11th slowest state), every order that drops it has its gain as the error. BT and MT "
            "agree with python-control's balred and modred (truncate); modred with DC matching keeps that gain "
            "and brings the loop norm near gamma_20. Figures and table: scripts/check_reduction.py, "
            "docs/experiments.md.")
    return ["", note]


def _hinfsyn_line(c: dict | None) -> str:
    if not c:
        return "-"
    if "error" in c:
        return f"failed ({c['error']})"
    return (f"reports gamma {c['gamma_reported']:.4g} (X-Riccati rcond {c['x_riccati_rcond']:.1e}), its loop "
            f"has norm {c['closed_loop_norm']:.4g}; ours: gamma bisection over SB10FD, each gamma verified")


def plots(design, reduced: dict, orders: list[int], out) -> list[str]:
    """Figures 4.40-4.44 (closed-loop |x2'' / x0A| per order and method; MSV of E8)."""
    import matplotlib

    from controllers.design import fullcar_hinf as fh  # heavy: imported on use, keeps `rig` start-up fast

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.logspace(-1, 2, 400)
    full = fh.frequency_response(design, design.K, f)
    passive = fh.frequency_response(design, None, f)
    paths = []

    def save(fig, name):
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(str(p))

    for fig_no, m in (("4_40", "ohnr"), ("4_41", "mt"), ("4_42", "bt")):
        fig, ax = plt.subplots(figsize=(7, 4.2))
        ax.loglog(f, passive, "k:", label="passive")
        ax.loglog(f, full, "k", lw=2, label="order 20")
        for k in orders:
            ax.loglog(f, fh.frequency_response(design, reduced[m][k], f), lw=1, label=f"order {k}")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|x2'' / x0A| [1/s^2]")
        ax.set_title(f"{METHOD_NAMES[m]}: front-left road to body acceleration (cf. Fig. {fig_no.replace('_', '.')})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        save(fig, f"reduce_fig{fig_no}_{m}.png")
    if 8 in orders:
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for m in ("mt", "bt", "ohnr"):
            ax.loglog(f, fh.error_sigma_max(design.K, reduced[m][8], f), label=METHOD_NAMES[m])
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("max singular value of E8 = K - K8")
        ax.set_title("MSV of E8 (cf. Fig. 4.43)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        save(fig, "reduce_fig4_43_msv_e8.png")
        fig, ax = plt.subplots(figsize=(7, 4.2))
        ax.loglog(f, passive, "k:", label="passive")
        ax.loglog(f, full, "k", lw=2, label="order 20")
        ax.loglog(f, fh.frequency_response(design, reduced["bt"][8], f), label="BT order 8")
        ax.loglog(f, fh.frequency_response(design, reduced["ohnr"][8], f), label="OHNR order 8")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|x2'' / x0A| [1/s^2]")
        ax.set_title("BT vs OHNR at order 8 (cf. Fig. 4.44)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        save(fig, "reduce_fig4_44_bt_vs_ohnr.png")
    return paths
