"""`rig design ga-lqg`: integrated structure + LQG optimisation of section 4.3 by a genetic
algorithm; prints our Tables 4.2 and 4.3 next to the chapter's and writes the convergence plot
(Figure 4.7) as PNG."""
from __future__ import annotations

import argparse
import time

from rig.commands import CommandSpec
from rig.commands.design._studies_common import make_executor, out_dir, pct, positive_int, progress, report
from rig.errors import ConfigError

HELP = "GA + LQG integrated optimisation of ks, kt, m1 (section 4.3, Tables 4.2-4.3)"
DESCRIPTION = ("Genetic algorithm over ks in [8000, 18000] N/m, kt in [80000, 180000] N/m, "
               "m1 in [30, 40] kg with an LQG controller designed per individual; index J of "
               "eq. 4.21 (weights 0.65/0.25/0.1, each RMS normalised by the initial passive car). "
               "RMS values from the closed-loop covariance (Lyapunov); Table 4.3 adds the semi-active "
               "realisation of the same LQGs (dissipative force only, simulated).")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="RNG seed (default 0)")
    p.add_argument("--population", type=int, default=100, help="population size (chapter: 100)")
    p.add_argument("--generations", type=int, default=200, help="generation cap (default 200)")
    p.add_argument("--speed", type=float, default=20.0, help="design speed [m/s] (chapter: 20)")
    p.add_argument("--gq", type=float, default=256e-6, help="road Gq(n0) [m^3] (chapter: 256e-6)")
    p.add_argument("--cs", type=float, default=1000.0, help="passive damping cs [N s/m] (not in the chapter; default 1000). With the default "
                        "--rho, cs below ~230 makes the GA raise ks, as the chapter does (README)")
    p.add_argument("--rho", type=float, default=1e-7, help="LQG control weight [1/N^2] (default 1e-7)")
    p.add_argument("--executor", choices=("process", "thread", "serial", "dask"), default="process",
                   help="how individuals are evaluated (default: process pool; dask needs 'distributed')")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="with --executor dask: a running scheduler (e.g. tcp://127.0.0.1:8786); "
                        "default: a local cluster of --workers processes")
    p.add_argument("--workers", type=int, default=2, help="pool workers (default 2)")
    p.add_argument("--json", action="store_true", help="print the tables as one JSON object")
    p.add_argument("--out", metavar="DIR", default=None, help="write ga_lqg_convergence.png and ga_lqg.json into DIR")
    p.set_defaults(func=run)


COMMAND = CommandSpec("ga-lqg", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    from controllers.design import ga, ga_lqg  # heavy: imported on use, keeps `rig` start-up fast
    positive_int("population", args.population, 2)
    positive_int("generations", args.generations, 0)
    positive_int("workers", args.workers)
    for name in ("speed", "gq", "cs", "rho"):
        v = getattr(args, name)
        if not (v > 0):
            raise ConfigError(f"--{name} must be > 0, got {v}")
    out = out_dir(args.out)
    say = progress("ga-lqg")
    setup = ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=args.cs), gq_n0=args.gq, speed=args.speed,
                              rho=args.rho)
    config = ga.GAConfig(population=args.population, max_generations=args.generations)
    t0 = time.monotonic()

    def on_gen(g, rec):
        if g % 5 == 0:
            say(f"generation {g}: f_max {rec['f_max']:.4f} f_min {rec['f_min']:.4f} "
                f"(delta f {rec['f_max'] - rec['f_min']:.3f}) Pm {rec['pm']:.3f}")

    executor = make_executor(args.executor, args.workers, args.scheduler)
    try:
        result, setup = ga_lqg.run_ga_lqg(setup, config, rng=args.seed, executor=executor, progress=on_gen)
    finally:
        if executor is not None:
            executor.shutdown()
    say(f"stopped after {result.generations} generations ({result.stop_reason}), "
        f"{result.evaluations} LQG designs, {time.monotonic() - t0:.1f} s")
    tables = ga_lqg.tables(result, setup)
    tables["history"] = result.history
    tables["seed"] = args.seed
    if out:
        png = out / "ga_lqg_convergence.png"
        plot_convergence(result.history, png)
        tables["plot"] = str(png)
    return report(tables, "ga_lqg", out, [tables["plot"]] if out else [], say, args.json, format_tables)


def format_tables(t: dict) -> str:
    ours, printed = t["table_4_2"]["ours"], t["table_4_2"]["chapter"]
    lines = ["Table 4.2  structure before / after integrated optimisation (ours | chapter)",
             f"{'':<8} {'m2 kg':>14} {'m1 kg':>14} {'ks N/m':>18} {'kt N/m':>20}"]
    for row in ("before", "after"):
        o, s = ours[row], printed[row]
        lines.append(f"{row:<8} {o['m2']:>6.0f} | {s['m2']:<5.0f} {o['m1']:>6.2f} | {s['m1']:<5.0f} "
                     f"{o['ks']:>8.0f} | {s['ks']:<7.0f} {o['kt']:>9.0f} | {s['kt']:<8.0f}")
    lines.append(f"J (eq. 4.21, passive initial car = 1): before {t['J_before']:.4f}, after {t['J_after']:.4f}; "
                 f"{t['generations']} generations, stop: {t['stop_reason']}")
    lq = t["lqg"]
    lines.append(f"LQG effective spring ks + Kc[x2-x1]: before {lq['effective_stiffness_before']:.0f} N/m, "
                 f"after {lq['effective_stiffness_after']:.0f} N/m")
    sens, dirs = t["sensitivity"], t["directions"]
    lines.append("J over each GA range, the others as found (lower -> upper bound): " + ", ".join(
        f"{k} {100 * v['change']:+.2f} %" for k, v in sens.items()))
    remark = ("  (ks barely moves J here: its direction is set by cs, rho and the sensor noise; README)"
              if abs(sens["ks"]["change"]) < 0.01 else "")
    lines.append("direction (ours | chapter): " + ", ".join(
        f"{k} {d['ours']} | {d['chapter']}" for k, d in dirs.items()) + remark)
    lines.append("")
    lines.append("Table 4.3  RMS, method 1 = integrated, method 2 = LQG on the initial structure (ours | chapter, diff)")
    lines.append("  (m1/m2 semi: the same LQG realised semi-actively, force only when it dissipates, "
                 "|U| <= 493 N; 100 s simulation)")
    lines.append(f"{'v m/s':<6} {'method':<8} {'sigma Fd N':>26} {'sigma x2dd m/s^2':>26} {'sigma x2-x1 m':>28}")
    for v, row in t["table_4_3"].items():
        for mth in ("method1", "method2"):
            o, s = row[mth], row[f"chapter_{mth}"] or {}
            cells = []
            for k, fmt in (("tyre_load", "{:.1f}"), ("body_accel", "{:.4f}"), ("travel", "{:.4f}")):
                sv = s.get(k)
                cells.append(f"{fmt.format(o[k]):>9} | {fmt.format(sv) if sv else '-':<8} {pct(o[k], sv):>5}")
            lines.append(f"{v:<6} {mth:<8} " + " ".join(cells))
        for mth in ("method1", "method2"):
            o = row.get(f"{mth}_semi_active")
            if o:
                lines.append(f"{v:<6} {mth[:1] + mth[-1] + ' semi':<8} {o['tyre_load']:>9.1f} {'':>15} "
                             f"{o['body_accel']:>9.4f} {'':>15} {o['travel']:>9.4f}")
        p = row["passive"]
        lines.append(f"{v:<6} {'passive':<8} {p['tyre_load']:>9.1f} {'':>15} {p['body_accel']:>9.4f} {'':>15} "
                     f"{p['travel']:>9.4f}")
    return "\n".join(lines)


def plot_convergence(history: list[dict], path) -> None:
    """Figure 4.7: J = 1/f of the best and the mean individual per generation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = [h["generation"] for h in history]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(g, [1.0 / h["f_max"] for h in history], label="best J")
    ax.plot(g, [1.0 / h["f_mean"] if h["f_mean"] > 0 else float("nan") for h in history], "--", label="1 / mean f")
    ax.set_xlabel("generation")
    ax.set_ylabel("J (eq. 4.21)")
    ax.set_title("GA + LQG convergence (cf. the chapter's Figure 4.7)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

