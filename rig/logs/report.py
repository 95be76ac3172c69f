"""`rig report`: metrics and plots from a run log (rig.logs.mcaplog).

Per corner that the drive moved: RMS and peak of body acceleration, suspension deflection and
dynamic tyre load, and for a bump the settling time (rig.logs.metrics). PNG plots: time histories,
PSDs, and the amplitude-frequency response post displacement -> body acceleration.
Works on a log cut by kill -9 (everything up to the last complete chunk).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from rig import CORNERS
from rig.errors import RigError
from rig.logs.mcaplog import LogData, read_log
from rig.logs.metrics import active_corners, corner_metrics, psd, response

SIGNAL_KEYS = {"post_disp": "POST_DISP", "body_accel": "BODY_ACCEL", "deflection": "DEFLECTION",
               "tyre_load": "TYRE_LOAD", "wheel_accel": "WHEEL_ACCEL"}


def history_from_log(data: LogData) -> dict[str, list[float]]:
    """RUN-time series from a log, keyed like rig.loop.shell.LoopResult.history."""
    samples = {rec["sample"]: rec for _, rec in data.topic("sample")}
    forces = {rec["sample"]: rec for _, rec in data.topic("force")}
    h: dict[str, list[float]] = {"t": [], "step": []}
    for c in CORNERS:
        for q in (*SIGNAL_KEYS, "current", "force", "drive"):
            h[f"{q}_{c}"] = []
    rate = float(data.config.get("rate_hz", 500.0))
    for _, cmd in data.topic("command"):
        if cmd.get("kind") != "sample" or cmd.get("step", -1) < 0:
            continue
        s = samples.get(cmd["sample"])
        if s is None:
            continue
        h["t"].append(cmd["step"] / rate)
        h["step"].append(cmd["step"])
        f = forces.get(cmd["sample"], {})
        for c in CORNERS:
            for q, key in SIGNAL_KEYS.items():
                h[f"{q}_{c}"].append(s.get(f"{key}_{c}", 0.0))
            h[f"current_{c}"].append(cmd.get(f"current_{c}", 0.0))
            h[f"drive_{c}"].append(cmd.get(f"drive_{c}", 0.0))
            h[f"force_{c}"].append(f.get(c, 0.0))
    return h


def log_saturation(data: LogData) -> tuple[dict[str, int], str]:
    """Signals that sat at an end of their DBC range in a run log: the run's own count from
    its summary (accepted frames, every signal), or for a log without one (killed run) the
    logged DAQ sample records counted against the DBC ranges. Returns (counts, what counted)."""
    summary = data.summary or {}
    if isinstance(summary.get("saturated"), dict):
        return {k: int(v) for k, v in summary["saturated"].items() if v}, "frames"
    from rig.loop.sample import DAQ_FRAMES
    from rig.wire.codec import Codec

    codec = Codec()
    ends = {}
    for name in DAQ_FRAMES:
        for sig in codec.message(name).signals:
            if sig.unit:
                lo, hi = codec.signal_range(name, sig.name)
                tol = 0.5 * sig.conversion.scale * (1e-3 if sig.unit.startswith("mm") else 1.0)
                ends[sig.name] = (lo + tol, hi - tol)
    counts = dict.fromkeys(ends, 0)
    for _, rec in data.topic("sample"):
        for sig, (lo, hi) in ends.items():
            v = rec.get(sig)
            if isinstance(v, (int, float)) and (v <= lo or v >= hi):
                counts[sig] += 1
    return {k: n for k, n in counts.items() if n}, "samples"


def build_report(log_path: str | Path, out_dir: str | Path | None = None, plots: bool = True) -> dict:
    """Read a log, compute metrics, write PNGs to ``out_dir``; return a JSON-able dict."""
    data = read_log(log_path)
    cfg = data.config
    if not cfg:
        raise RigError(f"{log_path}: no run configuration record; not a rig run log")
    kind = cfg.get("command")
    if isinstance(kind, str) and kind.startswith("identify"):
        raise RigError(f"{log_path} is the raw log of `rig {kind}`, not a run log: its results are in the "
                       f"{'lag' if kind == 'identify-lag' else 'damper'}.json and PNGs that command wrote")
    rate = float(cfg.get("rate_hz", 500.0))
    h = history_from_log(data)
    if not h["t"]:
        raise RigError(f"{log_path}: no RUN samples in the log (the run never left ARMED)")
    corners = active_corners(h) or [CORNERS[0]]
    profile = cfg.get("profile", {})
    name = str(profile.get("name", cfg.get("config", {}).get("profile", "")))
    bump = "bump" in name
    report = {
        "log": str(log_path), "complete_log": data.complete,
        "controller": cfg.get("controller"), "profile": name, "plant": cfg.get("plant"),
        "rate_hz": rate, "run_samples": len(h["t"]), "corners": corners,
        "metrics": corner_metrics(h, rate, bump=bump, corners=corners),
        "frames_logged": len(data.frames),
        "exit_reason": (data.summary or {}).get("exit_reason", "unknown (log has no summary)"),
        "plots": [],
    }
    report["saturated"], report["saturated_counted_in"] = log_saturation(data)
    if plots:
        out = Path(out_dir) if out_dir is not None else Path(log_path).with_suffix("")
        out.mkdir(parents=True, exist_ok=True)
        title = f"{cfg.get('controller')} / {name} / {cfg.get('plant')}"
        report["plots"] = [str(p) for p in write_plots({"run": h}, rate, corners, out, title)]
    return report


def write_plots(histories: Mapping[str, Mapping[str, Sequence[float]]], rate: float,
                corners: Sequence[str], out: Path, title: str = "", prefix: str = "") -> list[Path]:
    """Time histories, PSDs and post -> body accel response, one line per history (several
    histories overlay, e.g. the controllers of an experiment). Returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    rows = (("body_accel", "body accel [m/s$^2$]", 1.0), ("deflection", "deflection [mm]", 1e3),
            ("tyre_load", "tyre load [N]", 1.0), ("post_disp", "post [mm]", 1e3))
    # time histories
    fig, axes = plt.subplots(len(rows), len(corners), figsize=(5 * len(corners) + 2, 9), squeeze=False, sharex=True)
    for j, c in enumerate(corners):
        for i, (q, label, scale) in enumerate(rows):
            ax = axes[i][j]
            for name, h in histories.items():
                ax.plot(h["t"], np.asarray(h[f"{q}_{c}"]) * scale, lw=0.8, label=name)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(c)
        axes[-1][j].set_xlabel("t [s]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"time histories  {title}")
    fig.tight_layout()
    paths.append(_save(fig, out / f"{prefix}time_histories.png"))
    # PSDs
    fig, axes = plt.subplots(2, len(corners), figsize=(5 * len(corners) + 2, 7), squeeze=False)
    for j, c in enumerate(corners):
        for i, (q, label) in enumerate((("body_accel", "body accel PSD [(m/s$^2$)$^2$/Hz]"),
                                        ("tyre_load", "tyre load PSD [N$^2$/Hz]"))):
            ax = axes[i][j]
            for name, h in histories.items():
                f, p = psd(h[f"{q}_{c}"], rate)
                ax.semilogy(f[1:], p[1:], lw=0.8, label=name)
            ax.set_xlim(0, 25)
            ax.set_ylabel(label)
            ax.set_xlabel("f [Hz]")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(c)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"PSD  {title}")
    fig.tight_layout()
    paths.append(_save(fig, out / f"{prefix}psd.png"))
    # amplitude-frequency response post -> body acceleration
    fig, axes = plt.subplots(1, len(corners), figsize=(5 * len(corners) + 2, 4), squeeze=False)
    for j, c in enumerate(corners):
        ax = axes[0][j]
        for name, h in histories.items():
            f, mag = response(h[f"post_disp_{c}"], h[f"body_accel_{c}"], rate)
            keep = (f > 0.2) & (f <= 25)
            ax.semilogy(f[keep], mag[keep], lw=0.8, label=name)
        ax.set_title(f"{c}: post -> body accel")
        ax.set_xlabel("f [Hz]")
        ax.set_ylabel("|H| [(m/s$^2$)/m]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"amplitude-frequency response  {title}")
    fig.tight_layout()
    paths.append(_save(fig, out / f"{prefix}response.png"))
    return paths


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
