"""`rig profile NAME|FILE.csv`: build a drive profile for the 4 posts, check it against the post
limits, write it as CSV and a PNG (time history + PSD), print a one-line summary."""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from rig import CORNERS
from rig.commands import CommandSpec
from rig.errors import ConfigError, ProfileError
from rig.profiles.drive import (
    DEFAULT_RATE_HZ,
    DRIVE_SEED,
    PROFILES,
    PostLimits,
    check_limits,
    make_profile,
    save_drive_file,
)

HELP = "build, check and save a post drive profile (bump, random, random-road, iso-A..H, sweep)"
DESCRIPTION = ("Build a drive profile (or load FILE.csv), check it against the post stroke, velocity "
               "and acceleration limits, write CSV + PNG and print peak disp/vel/acc per corner. "
               f"Names: {', '.join(PROFILES)}. "
               "The chapter's rig drive \"random 0.1-20 Hz\" (4.4.4) gives no spectrum; it is read two ways: "
               "'random' = flat displacement PSD over 0.1-20 Hz, four independent posts, scaled to "
               "10 mm peak (mostly wheel-hop excitation); 'random-road' = a road's displacement PSD "
               "(ISO 8608 grade B, Gq ~ n^-2, at 72 km/h; --speed changes it) band-limited to the same "
               "0.1-20 Hz, at the road's own amplitude (about 11 mm RMS per post), rear posts a wheelbase "
               "behind the front ones (excites the 1.2 Hz body mode as a road does).")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", metavar="NAME|FILE", help="profile name or a drive file (.csv or RPC III .rsp) to check")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="length [s] (default: bump auto, random/iso 20, sweep 30)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ", help="sample rate [Hz] (default 500)")
    p.add_argument("--amplitude", type=float, default=None, metavar="M",
                   help="random: peak displacement [m] (default 0.010); sweep: displacement amplitude [m]; bump: height [m]")
    p.add_argument("--speed", type=float, default=None, metavar="KMH",
                   help="vehicle speed [km/h] for bump (default 5) and iso-* (default 72)")
    p.add_argument("--length", type=float, default=None, metavar="M", help="bump length [m] (default 0.5)")
    p.add_argument("--wheelbase", type=float, default=None, metavar="M", help="wheelbase [m] (default 3.1, the chapter's Table 4.12)")
    p.add_argument("--coherence", type=float, default=None, help="iso-*: left/right correlation 0..1 (default 0)")
    p.add_argument("--ramp", type=float, default=None, metavar="S", help="raised-cosine ramp in/out [s] (default 1)")
    p.add_argument("--seed", type=int, default=DRIVE_SEED,
                   help=f"RNG seed (default {DRIVE_SEED}, as in `rig run` and `rig experiment`: the profile "
                        "previewed here is the one a run with the same options plays)")
    p.add_argument("--stroke", type=float, default=None, metavar="M", help="post stroke limit [m] (default 0.100)")
    p.add_argument("--max-velocity", type=float, default=None, metavar="MPS", help="post velocity limit [m/s] (default 1.5)")
    p.add_argument("--max-acceleration", type=float, default=None, metavar="MPS2",
                   help="post acceleration limit [m/s^2] (default 150)")
    p.add_argument("--out", metavar="FILE.csv|FILE.rsp", default=None,
                   help="drive file to write: CSV, or RPC III when it ends .rsp/.drv/.tim (default NAME.csv)")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="PNG to write (default: the CSV's name .png)")
    p.add_argument("--check-only", action="store_true", help="check the limits, write nothing")
    p.add_argument("--no-check", action="store_true", help="write the profile even if it breaks a limit")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary line")
    p.set_defaults(func=run)


COMMAND = CommandSpec("profile", HELP, _arguments, DESCRIPTION)


def _options(args) -> dict:
    name = args.name
    opts: dict = {}
    kind = ("iso" if name == "random-road" else name.split("-")[0]) if name in PROFILES else "file"
    def need(flag: str, allowed: tuple[str, ...]) -> None:
        if kind not in allowed:
            raise ConfigError(f"{flag} does not apply to profile {name}")
    if args.amplitude is not None:
        need("--amplitude", ("random", "sweep", "bump", "chapter"))
        opts["height_m" if kind in ("bump", "chapter") else "amplitude_m"] = args.amplitude
    if args.speed is not None:
        need("--speed", ("bump", "chapter", "iso"))
        if not (math.isfinite(args.speed) and args.speed > 0):
            raise ConfigError(f"--speed must be a positive number of km/h, got {args.speed}")
        opts["speed_mps"] = args.speed / 3.6
    elif kind == "iso":
        opts["speed_mps"] = 20.0
    if args.length is not None:
        need("--length", ("bump", "chapter"))
        opts["length_m"] = args.length
    if args.wheelbase is not None:
        need("--wheelbase", ("bump", "chapter", "iso"))
        opts["wheelbase_m"] = args.wheelbase
    if args.coherence is not None:
        need("--coherence", ("iso",))
        opts["coherence"] = args.coherence
    if args.ramp is not None:
        need("--ramp", ("bump", "chapter", "random", "sweep", "iso"))
        opts["ramp_s"] = args.ramp
    return opts


def _limits(args) -> PostLimits:
    base = PostLimits()
    return PostLimits(
        stroke_m=base.stroke_m if args.stroke is None else args.stroke,
        velocity_mps=base.velocity_mps if args.max_velocity is None else args.max_velocity,
        acceleration_mps2=base.acceleration_mps2 if args.max_acceleration is None else args.max_acceleration,
    )


def run(args) -> int:
    if args.check_only and args.no_check:
        raise ConfigError("--check-only and --no-check exclude each other")
    limits = _limits(args)
    opts = _options(args)
    prof = make_profile(args.name, duration=args.duration, rate=args.rate, seed=args.seed, limits=limits,
                        check=False, **opts)
    verdict = "ok"
    try:
        check_limits(prof, limits)
    except ProfileError as exc:
        if not args.no_check:
            raise
        verdict = f"REFUSED: {exc}"
    result = {"profile": prof.metadata.get("name", args.name), "duration_s": prof.duration_s,
              "rate_hz": prof.rate_hz, "seed": args.seed, "limits": asdict(limits),
              "peaks": prof.peaks(), "check": verdict}
    if not args.check_only:
        out = Path(args.out) if args.out else Path(f"{prof.metadata.get('name', 'profile')}.csv")
        png = Path(args.plot) if args.plot else out.with_suffix(".png")
        save_drive_file(prof, out)
        plot_profile(prof, png, limits)
        result.update(csv=str(out), plot=str(png))
        print(f"profile: wrote {out} and {png}", file=sys.stderr)
    if args.json:
        print(json.dumps(result, default=float))
    else:
        print(prof.summary() + f" [{verdict}]")
    return 0


def plot_profile(prof, path: Path, limits: PostLimits | None = None) -> None:
    """Displacement, velocity and acceleration the setpoints ask of each post, each against its
    post limit (dashed red), and the Welch PSD (m^2/Hz, log-log). Long profiles get their
    time panels as the whole record (thin lines) plus a 2 s zoom on the busiest moment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import signal

    limits = limits or PostLimits()
    v, a = prof.derivatives()
    t = prof.t
    fig = plt.figure(figsize=(12, 10))
    gs = fig.add_gridspec(4, 2, width_ratios=[2.2, 1])
    panels = ((prof.x * 1e3, "displacement [mm]", limits.stroke_m * 1e3),
              (v, "velocity [m/s]", limits.velocity_mps),
              (a, "acceleration [m/s$^2$]", limits.acceleration_mps2))
    # zoom: 2 s around the largest acceleration demand
    k_peak = int(np.argmax(np.abs(a).max(axis=1)))
    half = min(1.0, prof.duration_s / 2)
    z0 = max(0.0, min(t[k_peak] - half, prof.duration_s - 2 * half))
    zoom = (t >= z0) & (t <= z0 + 2 * half)
    for row, (data, label, lim) in enumerate(panels):
        ax = fig.add_subplot(gs[row, 0])
        axz = fig.add_subplot(gs[row, 1])
        for i, c in enumerate(CORNERS):
            ax.plot(t, data[:, i], lw=0.5, label=c)
            axz.plot(t[zoom], data[zoom, i], lw=0.9)
        peak = float(np.abs(data).max())
        for axx in (ax, axz):
            for sgn in (1, -1):
                axx.axhline(sgn * lim, color="red", ls="--", lw=1.0)
            axx.set_ylim(-1.15 * max(lim, peak), 1.15 * max(lim, peak))
            axx.grid(True, alpha=0.3)
        ax.set_ylabel(label)
        ax.text(0.01, 0.92, f"peak {peak:.3g} of limit {lim:g} ({100 * peak / lim:.0f} %)", transform=ax.transAxes,
                fontsize=8, va="top", bbox=dict(facecolor="white", alpha=0.7, lw=0))
        if row == 0:
            ax.set_title(prof.summary()[:110], fontsize=8)
            ax.legend(fontsize=7, ncol=4, loc="lower right")
            axz.set_title(f"zoom {z0:.1f}-{z0 + 2 * half:.1f} s (largest acceleration)", fontsize=8)
        if row == 2:
            ax.set_xlabel("t [s]")
            axz.set_xlabel("t [s]")
    ax2 = fig.add_subplot(gs[3, :])
    nper = int(min(prof.n, 2 ** int(math.ceil(math.log2(max(prof.rate_hz * 10, 16))))))
    top = 0.0
    for i, c in enumerate(CORNERS):
        if prof.metadata.get("kind") == "bump":  # a transient: one periodogram of the whole record
            f, p = signal.periodogram(prof.x[:, i], fs=prof.rate_hz)
        else:
            f, p = signal.welch(prof.x[:, i], fs=prof.rate_hz, nperseg=nper)
        ok = (f > 0) & (p > 0)
        if ok.any():
            ax2.loglog(f[ok], p[ok], lw=0.8, label=c)
            top = max(top, float(p[ok].max()))
    if top > 0:
        ax2.set_ylim(top * 1e-7, top * 10)  # 7 decades: the band's slope, not the FFT's floor
    ax2.set_xlabel("f [Hz]")
    ax2.set_ylabel("displacement PSD [m$^2$/Hz]")
    ax2.set_xlim(0.05, min(100.0, prof.rate_hz / 2))
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
