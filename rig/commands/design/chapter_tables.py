"""`rig design chapter-tables`: our Tables 4.6, 4.7, 4.8 (section 4.4.3) from the in-process
closed-loop simulation, beside the chapter's printed numbers (controllers.chapter_tables)."""
from __future__ import annotations

import argparse
import json
import math
import sys

from controllers.params import current_name
from rig.commands import CommandSpec
from rig.errors import ConfigError

DESCRIPTION = """\
Simulates passive (constant minimum current), controller I (SMC with the lag-compensating
ring buffer, K designed for 28 ms) and controller II (same law designed with tau = 0) on the
quarter car of eq. 4.34 with the damper lag as the pure dead time of eq. 4.34:
  Table 4.6  bump of eq. 4.44 (30 km/h, 0.1 m, 0.06 m), 28 ms lag: peaks, settling times;
  Table 4.7  controller I,  random road of 4.4.3.2 (grade B, 70 km/h), RMS over lags 0-45 ms;
  Table 4.8  controller II, same road.
Each under both actuator assumptions: an ideal force actuator and the MR damper. Extra rows at
0.9x and 1.1x each controller's exact delay margin show where it loses stability.
The chapter's numbers are printed beside ours (Table 4.7's 30 ms deflection 0.225 is a known slip).
"""


HELP = "our Tables 4.6-4.8 beside the chapter's"


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--damper", type=current_name, default="chapter", help="damper preset: chapter (Table 4.5, default: this study reproduces the chapter, whose damper it is; `rig run` defaults to automotive, the virtual plant's) or automotive")
    p.add_argument("--gains", type=current_name, choices=("designed", "chapter"), default="designed",
                   help="SMC gains: designed or the chapter's printed ones (`chapter`); default designed")
    p.add_argument("--duration", type=float, default=20.0, help="random-road length [s] (first 2 s skipped); default 20")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument("--out", default=None, help="directory for PNG plots (bump histories, RMS over lag); none by default")
    p.set_defaults(func=run)


COMMAND = CommandSpec("chapter-tables", HELP, _arguments, DESCRIPTION, argparse.RawDescriptionHelpFormatter)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "item"):
        return _jsonable(obj.item())
    return obj


def _f(x, nd=3) -> str:
    return "  div." if x is None else f"{x:.{nd}f}"


def format_tables(t: dict) -> str:
    """Plain-text rendering of controllers.chapter_tables.chapter_tables()."""
    lines = [f"damper {t['damper']}, {t['gains']} gains, lag model: {t['lag_model']}"]
    m = t["margins"]
    lines.append("delay margins: " + ", ".join(
        f"controller {c}: exact {_ms(v['exact_margin_s'])}, LMI {_ms(v['lmi_margin_s'])}" for c, v in m.items())
        + f"  (chapter: {1000 * t['chapter_critical_lag_s']:.0f} ms)")
    p = t["passive_random_rms"]
    lines.append(f"passive random-road RMS: accel {p['body_accel_mps2']:.3f} m/s^2, deflection "
                 f"{p['deflection_cm']:.3f} cm, tyre {p['tyre_defl_cm']:.3f} cm")
    for act, rows in t["table_4_6"].items():
        lines.append(f"\nTable 4.6 (bump, 28 ms, actuator {act})      ours: peak  settle chapter: peak  settle  | peak gain ours/chapter")
        for resp, laws in rows.items():
            for name, r in laws.items():
                gain = ""
                if name != "passive":
                    chapter_gain = 100 * (1 - r["chapter_peak"] / laws["passive"]["chapter_peak"])
                    ours = r.get("peak_improvement_pct")
                    gain = f"{_f(ours, 1):>7}% / {chapter_gain:.1f}%"
                lines.append(f"  {resp:16s} {name:14s} {_f(r['peak'], 2):>8} {_f(r['settling_s'], 2):>7}   "
                             f"{r['chapter_peak']:>9.2f} {r['chapter_settling_s']:>7.2f}  | {gain}")
    for key, title in (("table_4_7", "Table 4.7 controller I"), ("table_4_8", "Table 4.8 controller II")):
        for act, rows in t[key].items():
            lines.append(f"\n{title} (random road, actuator {act})")
            lines.append("  lag ms   accel  defl cm  tyre cm  stable | chapter: accel  defl cm  tyre cm")
            for r in rows:
                s = r["chapter"]
                printed = (f"{s['body_accel_mps2']:>14.3f} {s['deflection_cm']:>8.3f} {s['tyre_defl_cm']:>8.3f}" if s else "")
                lines.append(f"  {r['lag_ms']:6.1f} {_f(r['body_accel_mps2']):>7} {_f(r['deflection_cm']):>8} "
                             f"{_f(r['tyre_defl_cm']):>8} {'yes' if r['stable'] else 'NO':>7} | {printed}")
    return "\n".join(lines)


def write_plots(t: dict, out: str, damper: str, gains: str) -> list[str]:
    """bump_<actuator>.png (Figures 4.13-4.15 analogue) and rms_vs_lag.png (Tables 4.7/4.8)."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from controllers.chapter_tables import bump_runs

    d = Path(out)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"--out {out} exists and is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for act in ("ideal", "mr"):
        runs = bump_runs(damper, gains, act)
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        for name, r in runs.items():
            axes[0].plot(r.t, r.body_accel, label=name)
            axes[1].plot(r.t, 100 * r.deflection, label=name)
            axes[2].plot(r.t, 100 * r.tyre_defl, label=name)
        for ax, lab in zip(axes, ("body accel [m/s^2]", "deflection [cm]", "tyre defl. [cm]")):
            ax.set_ylabel(lab)
            ax.grid(True, alpha=0.3)
        axes[0].legend()
        axes[2].set_xlabel("t [s]")
        fig.suptitle(f"bump eq. 4.44, 28 ms lag, {act} actuator, damper {damper}")
        path = d / f"bump_{act}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(str(path))
    fig, ax = plt.subplots(figsize=(8, 5))
    for key, lab in (("table_4_7", "I"), ("table_4_8", "II")):
        for act, style in (("ideal", "-"), ("mr", "--")):
            rows = [r for r in t[key][act] if r["lag_ms"] <= 50 and r["body_accel_mps2"] is not None]
            ax.plot([r["lag_ms"] for r in rows], [r["body_accel_mps2"] for r in rows], style, marker="o",
                    label=f"controller {lab}, {act}")
        printed = [(r["lag_ms"], r["chapter"]["body_accel_mps2"]) for r in t[key]["ideal"] if r["chapter"]]
        ax.plot(*zip(*printed), ":", marker="x", label=f"chapter's controller {lab}")
    ax.axhline(t["passive_random_rms"]["body_accel_mps2"], color="k", lw=0.8, label="passive")
    ax.set_xlabel("lag [ms]")
    ax.set_ylabel("RMS body acceleration [m/s^2]")
    ax.set_title(f"Tables 4.7/4.8, damper {damper} (missing points: diverged)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    path = d / "rms_vs_lag.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    paths.append(str(path))
    return paths


def _ms(x) -> str:
    return "inf" if x is None else f"{1000 * x:.1f} ms"


def run(args) -> int:
    from controllers.chapter_tables import chapter_tables
    from controllers.params import DAMPER_PRESETS

    if args.damper not in DAMPER_PRESETS:
        raise ConfigError(f"unknown damper preset {args.damper!r}; known: {', '.join(DAMPER_PRESETS)}")
    if not (math.isfinite(args.duration) and 5.0 <= args.duration <= 600.0):
        raise ConfigError(f"--duration must be between 5 and 600 s, got {args.duration}")

    def progress(msg: str) -> None:
        print(f"chapter-tables: {msg}", file=sys.stderr, flush=True)

    t = chapter_tables(args.damper, args.gains, args.duration, progress)
    if args.out:
        for path in write_plots(t, args.out, args.damper, args.gains):
            progress(f"wrote {path}")
    if args.json:
        print(json.dumps(_jsonable(t)))
    else:
        print(format_tables(t))
    return 0
