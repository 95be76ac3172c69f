"""Plots of a `rig experiment` campaign, drawn for an engineer reading them.

Per plant and drive (controllers overlaid, passive always drawn in black):
- ``*_transmissibility.png`` (random drives): post displacement -> body acceleration,
  H1 = S_xy / S_xx from cross-spectra averaged over the seeds and the driven corners, one
  Hann segment per 20 s record, so the frequency resolution is 1 / record length (0.05 Hz
  for 20 s, enough to resolve the ~1.2 Hz body mode); magnitude [(m/s^2)/m], phase [deg] and
  coherence, on a log frequency axis 0.3-20 Hz (the drives' band);
- ``*_psd.png``: Welch PSDs of body acceleration and tyre load (averaged over seeds and
  corners), log-log, 0.3-50 Hz, y limits from the data (4 decades below the peak);
- ``*_time.png``: a 3 s window of one seed (the first) on the first corner: body acceleration,
  suspension deflection, tyre load and coil current, one panel each.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy import signal as sps

COLORS = {"passive": "black", "skyhook": "tab:green", "II": "tab:orange", "I": "tab:blue", "lqg": "tab:purple"}
STYLE = {"passive": {"lw": 1.6, "ls": "-"}, "skyhook": {"lw": 1.0, "ls": "--"}, "II": {"lw": 1.2, "ls": "-"},
         "I": {"lw": 1.2, "ls": "-"}}
F_MIN, F_MAX = 0.3, 20.0
"""Frequency axis of the transmissibility: the drives carry no energy above 20 Hz."""


def _style(c: str) -> dict:
    return {"color": COLORS.get(c, None), **STYLE.get(c, {"lw": 1.0})}


def transmissibility(records: Sequence[dict], corners: Sequence[str], rate: float):
    """(f, H, coherence, n_averages): H1 = <S_xy> / <S_xx> with x the post displacement and y
    the body acceleration, cross-spectra of one Hann segment per record and corner, averaged.
    Resolution rate / n = 1 / record length."""
    segs = []
    for r in records:
        h = r["history"]
        for c in corners:
            x = np.asarray(h.get(f"post_disp_{c}", []), float)
            y = np.asarray(h.get(f"body_accel_{c}", []), float)
            if x.size > 16 and y.size == x.size:
                segs.append((x - x.mean(), y - y.mean()))
    if not segs:
        return None
    n = min(len(s[0]) for s in segs)
    sxx = syy = sxy = 0.0
    for x, y in segs:
        f, pxx = sps.welch(x[:n], fs=rate, window="hann", nperseg=n, detrend=False)
        _, pyy = sps.welch(y[:n], fs=rate, window="hann", nperseg=n, detrend=False)
        _, pxy = sps.csd(x[:n], y[:n], fs=rate, window="hann", nperseg=n, detrend=False)
        sxx, syy, sxy = sxx + pxx, syy + pyy, sxy + pxy
    with np.errstate(divide="ignore", invalid="ignore"):
        H = sxy / sxx
        coh = np.abs(sxy) ** 2 / (sxx * syy)
    return f, H, coh, len(segs)


def averaged_psd(records: Sequence[dict], corners: Sequence[str], key: str, rate: float, nperseg: int = 2048):
    ps = []
    for r in records:
        for c in corners:
            y = np.asarray(r["history"].get(f"{key}_{c}", []), float)
            if y.size >= nperseg:
                f, p = sps.welch(y - y.mean(), fs=rate, nperseg=nperseg)
                ps.append(p)
    if not ps:
        return None
    return f, np.mean(ps, axis=0)


def write_experiment_plots(records: Sequence[dict], plants: Sequence[str], drives: Sequence[str],
                           controllers: Sequence[str], out_dir: Path, plot_seed: int = 1) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rig.loop.run import PLANT_CORNERS

    paths: list[str | None] = []  # None: a figure with nothing to draw
    for plant in plants:
        corners = PLANT_CORNERS[plant]
        for drive in drives:
            recs = [r for r in records if r["plant"] == plant and r["drive"] == drive and r.get("history")]
            if not recs:
                continue
            rate = float(recs[0]["summary"].get("rate_hz", 500.0))
            by_c = {c: [r for r in recs if r["controller"] == c] for c in controllers}
            title = f"{plant} plant, {drive}"
            prefix = f"{plant}_{drive}_"
            if drive != "bump":
                paths.append(_transmissibility_png(plt, by_c, corners, rate, title, out_dir / f"{prefix}transmissibility.png"))
            paths.append(_psd_png(plt, by_c, corners, rate, title, out_dir / f"{prefix}psd.png", bump=drive == "bump"))
            paths.append(_time_png(plt, by_c, corners[0], rate, title, out_dir / f"{prefix}time.png",
                                   plot_seed, bump=drive == "bump"))
    return [p for p in paths if p]


def _transmissibility_png(plt, by_c, corners, rate, title, path: Path) -> str | None:
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 9), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 2, 1.5]})
    res_hz = None
    navg = 0
    for c, recs in by_c.items():
        tr = transmissibility(recs, corners, rate)
        if tr is None:
            continue
        f, H, coh, navg = tr
        keep = (f >= F_MIN) & (f <= F_MAX)
        res_hz = f[1] - f[0]
        st = _style(c)
        a1.loglog(f[keep], np.abs(H[keep]), label=c, **st)
        a2.semilogx(f[keep], np.degrees(np.angle(H[keep])), **st)
        a3.semilogx(f[keep], coh[keep], **st)
    if res_hz is None:
        plt.close(fig)
        return None
    a1.set_ylabel("|H| post disp -> body accel\n[(m/s$^2$)/m]")
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=9)
    for fm, lab in ((1.2, "body mode"), (11.0, "wheel hop")):
        for a in (a1, a2, a3):
            a.axvline(fm, color="grey", lw=0.6, ls=":")
        a1.text(fm * 1.03, a1.get_ylim()[0] * 1.5, lab, fontsize=8, color="grey")
    a2.set_ylabel("phase [deg]")
    a2.set_ylim(-180, 180)
    a2.set_yticks([-180, -90, 0, 90, 180])
    a2.grid(True, which="both", alpha=0.3)
    a3.set_ylabel("coherence")
    a3.set_ylim(0, 1.05)
    a3.grid(True, which="both", alpha=0.3)
    a3.set_xlabel("f [Hz]")
    a3.set_xlim(F_MIN, F_MAX)
    fig.suptitle(f"transmissibility  {title}\n(H1, {navg} records x corners averaged per controller, "
                 f"resolution {res_hz:.3f} Hz)", fontsize=10)
    fig.tight_layout()
    return _save(plt, fig, path)


def _psd_png(plt, by_c, corners, rate, title, path: Path, bump: bool) -> str | None:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    drawn = False
    for ax, (key, label) in zip(axes, (("body_accel", "body accel PSD [(m/s$^2$)$^2$/Hz]"),
                                       ("tyre_load", "tyre load PSD [N$^2$/Hz]"))):
        top = 0.0
        for c, recs in by_c.items():
            nper = 1024 if bump else 2048
            ps = averaged_psd(recs, corners, key, rate, nper)
            if ps is None:
                continue
            f, p = ps
            keep = (f >= F_MIN) & (f <= 50.0)
            ax.loglog(f[keep], p[keep], label=c, **_style(c))
            top = max(top, float(p[keep].max()))
            drawn = True
        if top > 0:
            ax.set_ylim(top * 1e-4, top * 3)
        ax.set_xlim(F_MIN, 50.0)
        ax.set_xlabel("f [Hz]")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    if not drawn:
        plt.close(fig)
        return None
    axes[0].legend(fontsize=9)
    fig.suptitle(f"PSD  {title} (Welch, averaged over seeds and corners)", fontsize=10)
    fig.tight_layout()
    return _save(plt, fig, path)


def _time_png(plt, by_c, corner, rate, title, path: Path, seed: int, bump: bool) -> str | None:
    rows = (("body_accel", "body accel [m/s$^2$]", 1.0), ("deflection", "deflection [mm]", 1e3),
            ("tyre_load", "tyre load [kN]", 1e-3), ("current", "coil current [A]", 1.0))
    fig, axes = plt.subplots(len(rows), 1, figsize=(10, 9), sharex=True)
    drawn = False
    window = None
    for c, recs in by_c.items():
        rec = next((r for r in recs if r["seed"] == seed), recs[0] if recs else None)
        if rec is None:
            continue
        h = rec["history"]
        t = np.asarray(h.get("t", []), float)
        if t.size == 0:
            continue
        if window is None:
            window = _window(h, corner, t, bump)
        sel = (t >= window[0]) & (t <= window[1])
        for ax, (q, label, k) in zip(axes, rows):
            y = np.asarray(h.get(f"{q}_{corner}", []), float)
            if y.size == t.size:
                ax.plot(t[sel], y[sel] * k, label=c, **_style(c))
                ax.set_ylabel(label)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    assert window is not None  # set with the first curve drawn
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=9, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"time histories  {title}, corner {corner}, seed {seed}, {window[1] - window[0]:.0f} s window",
                 fontsize=10)
    fig.tight_layout()
    return _save(plt, fig, path)


def _window(h, corner, t, bump: bool) -> tuple[float, float]:
    """3 s around the bump (from 0.3 s before the post moves) or the middle of a random run."""
    if bump:
        post = np.abs(np.asarray(h.get(f"post_disp_{corner}", []), float))
        moved = np.nonzero(post > 1e-3)[0]
        t0 = float(t[moved[0]]) - 0.3 if moved.size else float(t[0])
        return t0, t0 + 4.0
    mid = 0.5 * (float(t[0]) + float(t[-1]))
    return mid - 1.5, mid + 1.5


def _save(plt, fig, path: Path) -> str:
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)
