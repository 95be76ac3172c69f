"""`rig design road`: the ISO/GB road grades of Table 4.1 and the three time-domain generators of
section 4.2.2 (filtered white noise eq. 4.17, harmonic superposition, inverse FFT), each checked
against its target PSD over 0.011-2.83 1/m (Welch, 1/3-octave band powers)."""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

from rig.commands import CommandSpec
from rig.errors import ConfigError

HELP = "road grades (Table 4.1) and generators checked against their PSD"
DESCRIPTION = ("Generate an ISO 8608 / GB 7031 road of one grade at one speed with each "
               "generator of section 4.2.2 and print its RMS and PSD fit error next to Table 4.1.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grade", default="B", help="road grade A-H (default B)")
    p.add_argument("--speed", type=float, default=20.0, help="vehicle speed [m/s] (default 20, as the chapter)")
    p.add_argument("--seed", type=int, default=0, help="RNG seed (default 0)")
    p.add_argument("--duration", type=float, default=None,
                   help="signal length [s] (default: enough for a bandwidth-time product of 40 in the lowest 1/3 octave)")
    p.add_argument("--rate", type=float, default=None, help="sample rate [Hz] (default: >= 8 x the top frequency)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", default=None, help="write road_psd_<grade>.png and road_<grade>.json into DIR")
    p.set_defaults(func=run)


COMMAND = CommandSpec("road", HELP, _arguments, DESCRIPTION)


def run(args) -> int:
    from controllers import road  # heavy: imported on use, keeps `rig` start-up fast
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ConfigError(f"--speed must be a positive number of m/s, got {args.speed}")
    for key in ("duration", "rate"):
        v = getattr(args, key)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{key} must be positive, got {v}")
    try:
        road.grade(args.grade)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if args.rate is not None and args.rate < 2.2 * road.N_MAX * args.speed:
        raise ConfigError(f"--rate {args.rate:g} Hz is below 2.2 x the top road frequency "
                          f"{road.N_MAX * args.speed:.3g} Hz at {args.speed:g} m/s")
    result = road.road_study(args.grade, args.speed, seed=args.seed, duration=args.duration, rate=args.rate,
                             progress=lambda m: print(f"road: {m}", file=sys.stderr, flush=True),
                             keep_signals=args.out is not None)
    psds = result.pop("_psd", None)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        png = out / f"road_psd_{result['grade']}.png"
        plot_fit(result, psds, png)
        result["plot"] = str(png)
        (out / f"road_{result['grade']}.json").write_text(json.dumps(result, indent=2))
    if args.json:
        print(json.dumps(result))
    else:
        print(format_report(result))
    return 0


def format_report(r: dict) -> str:
    """Table 4.1 side by side with our closed-form RMS, then the generators' fit."""
    from controllers import road  # heavy: imported on use, keeps `rig` start-up fast
    lines = ["Table 4.1 (the chapter's) vs ours: RMS over 0.011 < n < 2.83 1/m, w = 2",
             f"{'grade':>5} {'Gq(n0) 1e-6 m^3':>16} {'bounds':>15} {'sigma chapter mm':>16} {'sigma ours mm':>14} {'diff %':>7}"]
    for g in road.GRADES.values():
        s = road.sigma_band(g.gq_n0_m3)
        lines.append(f"{g.name:>5} {g.gq_n0_m3 * 1e6:>16g} {g.lower_m3 * 1e6:>7g}-{g.upper_m3 * 1e6:<7g} "
                     f"{g.sigma_table_m * 1e3:>16.2f} {s * 1e3:>14.3f} {100 * (s / g.sigma_table_m - 1):>7.3f}")
    lines.append("")
    lines.append(f"grade {r['grade']} at {r['speed_mps']:g} m/s: band {r['band_hz'][0]:.3g}-{r['band_hz'][1]:.3g} Hz, "
                 f"velocity PSD {r['velocity_psd_m2_per_s2_hz']:.3g} m^2/s^2/Hz (eq. 4.11), "
                 f"{r['duration_s']:g} s at {r['rate_hz']:g} Hz, seed {r['seed']}")
    tol = r["tolerance_db"]
    lines.append(f"{'generator':<24} {'target':<40} {'RMS mm':>7} {'band RMS mm':>11} {'mean dB':>8} {'max dB':>7} "
                 f"ok (<= {tol['mean_abs_db']}/{tol['max_abs_db']} dB)")
    for gen in r["generators"]:
        lines.append(f"{gen['name']:<24} {gen['target']:<40} {gen['rms_m'] * 1e3:>7.3f} {gen['rms_band_m'] * 1e3:>11.3f} "
                     f"{gen['psd_fit_error_db']:>8.3f} {gen['psd_max_error_db']:>7.3f} {'yes' if gen['pass'] else 'NO'}")
        if "vs_eq_4_10_error_db" in gen:
            lines.append(f"{'':<24} {'(same signal vs eq. 4.10)':<40} {'':>7} {'':>11} "
                         f"{gen['vs_eq_4_10_error_db']:>8.3f} {gen['vs_eq_4_10_max_error_db']:>7.3f}")
    lines.append(f"RMS analytic {r['rms_analytic_m'] * 1e3:.3f} mm vs Table 4.1 {r['rms_table_m'] * 1e3:.2f} mm "
                 f"({r['rms_analytic_vs_table_pct']:+.3f} %)")
    if "plot" in r:
        lines.append(f"plot: {r['plot']}")
    return "\n".join(lines)


def plot_fit(r: dict, psds: dict, path: Path) -> None:
    """Spatial PSDs Gq(n) (Welch, mapped by eq. 4.9) of each generator against eq. 4.4 and eq. 4.14."""
    import matplotlib

    from controllers import road  # heavy: imported on use, keeps `rig` start-up fast

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    u, gq = r["speed_mps"], r["gq_n0_m3"]
    fig, ax = plt.subplots(figsize=(8, 5.5))
    edges = road.third_octave_edges(road.N_MIN, road.N_MAX)
    for name, (f, p) in psds.items():
        n, gn = road.temporal_to_spatial(f[1:], p[1:], u)
        line, = ax.loglog(n, gn, lw=0.5, alpha=0.25)
        # 1/3-octave band means: what the fit error is computed on
        mids, means = [], []
        for a, b in itertools.pairwise(edges):
            sel = (n >= a) & (n < b)
            if sel.any():
                mids.append(math.sqrt(a * b))
                means.append(gn[sel].mean())
        ax.loglog(mids, means, "o-", ms=4, color=line.get_color(), label=f"{name} (1/3-octave means)")
    n = np.geomspace(road.N_MIN / 3, road.N_MAX * 2, 300)
    ax.loglog(n, road.gq_spatial(n, gq), "k-", lw=2, label="eq. 4.4 (w = 2)")
    ax.loglog(n, road.fwn_target_psd(n * u, u, gq) * u, "k--", lw=1.5, label="eq. 4.14 (FWN target)")
    for edge in (road.N_MIN, road.N_MAX):
        ax.axvline(edge, color="grey", ls=":")
    ax.set_xlim(road.N_MIN / 3, road.N_MAX * 2)
    ax.set_ylim(float(road.gq_spatial(road.N_MAX * 2, gq)) / 30, float(road.gq_spatial(road.N_MIN / 3, gq)) * 10)
    ax.set_xlabel("spatial frequency n [1/m]")
    ax.set_ylabel("Gq(n) [m^3]")
    ax.set_title(f"grade {r['grade']} at {u:g} m/s: generators vs target (band 0.011-2.83 1/m)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
