"""`rig report`: metrics and plots from a run log (rig.logs.mcaplog).

Per corner that the drive moved: RMS and peak of body acceleration, suspension deflection and
dynamic tyre load, and for a bump the settling time (rig.logs.metrics). PNG plots: time histories,
PSDs, and the amplitude-frequency response post displacement -> body acceleration.
Works on a log cut by kill -9 (everything up to the last complete chunk).
"""
from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from rig import CORNERS
from rig.errors import RigError
from rig.logs.history import MEASURED, RunHistory
from rig.logs.mcaplog import LogData
from rig.logs.metrics import Series, active_corners, corner_metrics, psd, response
from rig.logs.scan import LogColumns, columns_from_records, read_columns


def _columns(data: LogData | LogColumns) -> LogColumns:
    if isinstance(data, LogColumns):
        return data
    return columns_from_records(data.records, data.raw_topic, data.complete, data.frame_count)


def _lookup(ids: np.ndarray, wanted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``wanted``, the index of the last record whose id is it, and whether
    there is one (a dict ``{id: record}`` built in write order, vectorised)."""
    if ids.size == 0:
        return np.zeros(wanted.size, dtype=np.int64), np.zeros(wanted.size, dtype=bool)
    by = np.argsort(ids, kind="stable")
    srt = ids[by]
    pos = np.searchsorted(srt, wanted, side="right") - 1
    ok = pos >= 0
    pos = np.where(ok, pos, 0)
    ok &= srt[pos] == wanted
    return by[pos], ok


def report_keys() -> dict[str, list[str]]:
    """The keys of each topic that :func:`history_from_log` and :func:`log_saturation` use."""
    sample = ["sample", *(f"{key}_{c}" for key in MEASURED.values() for c in CORNERS)]
    sample += [s for s in _daq_ends() if s not in sample]
    return {"sample": sample,
            "command": ["kind", "step", "sample", *(f"{q}_{c}" for q in ("current", "drive") for c in CORNERS)],
            "force": ["sample", *CORNERS]}


def history_from_log(data: LogData | LogColumns) -> RunHistory:
    """RUN-time series from a log (read with :func:`rig.logs.scan.read_columns`, or every
    record with read_log) in the loop's layout (rig.logs.history.RunHistory, numpy arrays): one entry per
    ``/rig/command`` record of kind ``sample`` with a step >= 0 whose sample was logged (the
    last ``/rig/sample`` record of that number); a key no record of its topic has reads 0."""
    cols = _columns(data)
    rate = float(cols.config.get("rate_hz", 500.0))
    n_cmd = cols.column("command", "t").size
    kind = cols.column("command", "kind")
    step = cols.column("command", "step")
    is_sample = (kind == "sample") if kind.dtype == object else np.zeros(n_cmd, dtype=bool)
    with np.errstate(invalid="ignore"):
        keep = is_sample & (step >= 0)
    cmd_sample = cols.column("command", "sample")
    s_idx, found = _lookup(cols.column("sample", "sample"), cmd_sample)
    keep &= found
    rows = np.nonzero(keep)[0]
    s_rows = s_idx[rows]
    f_idx, f_found = _lookup(cols.column("force", "sample"), cmd_sample[rows])

    def take(topic: str, key: str, at: np.ndarray, ok: np.ndarray | None = None) -> np.ndarray:
        if key not in cols.columns.get(topic, {}):
            return np.zeros(at.size)
        col = np.asarray(cols.columns[topic][key], dtype=float)
        if not col.size:
            return np.zeros(at.size)
        if at.size and at[-1] - at[0] + 1 == at.size and np.all(np.diff(at) == 1):
            out = col[at[0]:at[-1] + 1]  # the usual case: consecutive records, a view (no copy)
        else:
            out = col[at]
        return out if ok is None else np.where(ok, out, 0.0)

    steps = step[rows]
    h: dict[str, np.ndarray] = {"t": steps / rate, "step": steps.astype(np.int64)}
    for c in CORNERS:
        for q, key in MEASURED.items():
            h[f"{q}_{c}"] = take("sample", f"{key}_{c}", s_rows)
        h[f"current_{c}"] = take("command", f"current_{c}", rows)
        h[f"drive_{c}"] = take("command", f"drive_{c}", rows)
        h[f"force_{c}"] = take("force", c, f_idx, f_found)
    return RunHistory(rate, h)


@functools.cache
def _daq_ends() -> dict[str, tuple[float, float]]:
    """DAQ signal (with a unit) -> the values at which it counts as saturated (within half a
    step of its DBC range's ends, SI)."""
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
    return ends


def log_saturation(data: LogData | LogColumns) -> tuple[dict[str, int], str]:
    """Signals that sat at an end of their DBC range in a run log: the run's own count from
    its summary (accepted frames, every signal), or for a log without one (killed run) the
    logged DAQ sample records counted against the DBC ranges. Returns (counts, what counted)."""
    summary = data.summary or {}
    if isinstance(summary.get("saturated"), dict):
        return {k: int(v) for k, v in summary["saturated"].items() if v}, "frames"
    cols = _columns(data)
    counts = {}
    for sig, (lo, hi) in _daq_ends().items():
        v = cols.column("sample", sig)
        if v.dtype == object:
            v = np.array([x if isinstance(x, (int, float)) else np.nan for x in v], dtype=float)
        with np.errstate(invalid="ignore"):
            counts[sig] = int(np.count_nonzero((v <= lo) | (v >= hi)))
    return {k: n for k, n in counts.items() if n}, "samples"


def build_report(log_path: str | Path, out_dir: str | Path | None = None, plots: bool = True,
                 progress: Callable[[int], None] | None = None) -> dict:
    """Read a log, compute metrics, write PNGs to ``out_dir``; return a JSON-able dict.
    ``progress`` gets the bytes of the log read so far (rig.logs.scan.read_columns)."""
    data = read_columns(log_path, ("sample", "command", "force"), keys=report_keys(), progress=progress)
    cfg = data.config
    if not cfg:
        raise RigError(f"{log_path}: no run configuration record; not a rig run log")
    kind = cfg.get("command")
    if isinstance(kind, str) and kind.startswith("identify"):
        raise RigError(f"{log_path} is the raw log of `rig {kind}`, not a run log: its results are in the "
                       f"{'lag' if kind == 'identify-lag' else 'damper'}.json and PNGs that command wrote")
    rate = float(cfg.get("rate_hz", 500.0))
    h = history_from_log(data)
    if not len(h["t"]):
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
        "frames_logged": data.frame_count,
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


def write_plots(histories: Mapping[str, Mapping[str, Series]], rate: float,
                corners: Sequence[str], out: Path, title: str = "", prefix: str = "") -> list[Path]:
    """Time histories, PSDs and post -> body accel response, one line per history (several
    histories overlay, e.g. the controllers of an experiment). Returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def figure(name: str, suptitle: str, rows, height: float, draw, xlabel: str, *, title=str,
               xlim=None, sharex: bool = False) -> Path:
        """One figure: a column per corner, a row per (quantity, y label, scale) of ``rows``,
        ``draw(ax, history, quantity, corner, scale, label)`` for each history."""
        fig, axes = plt.subplots(len(rows), len(corners), figsize=(5 * len(corners) + 2, height),
                                 squeeze=False, sharex=sharex)
        for j, c in enumerate(corners):
            for i, (q, ylabel, scale) in enumerate(rows):
                ax = axes[i][j]
                for label, h in histories.items():
                    draw(ax, h, q, c, scale, label)
                if xlim is not None:
                    ax.set_xlim(*xlim)
                ax.set_ylabel(ylabel)
                if not sharex or i == len(rows) - 1:
                    ax.set_xlabel(xlabel)
                ax.grid(alpha=0.3)
                if i == 0:
                    ax.set_title(title(c))
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"{suptitle}  {title_text}")
        fig.tight_layout()
        return _save(fig, out / f"{prefix}{name}.png")

    def time_history(ax, h, q, c, scale, label):
        ax.plot(h["t"], np.asarray(h[f"{q}_{c}"]) * scale, lw=0.8, label=label)

    def spectrum(ax, h, q, c, scale, label):
        f, p = psd(h[f"{q}_{c}"], rate)
        ax.semilogy(f[1:], p[1:], lw=0.8, label=label)

    def post_to_body(ax, h, q, c, scale, label):
        f, mag = response(h[f"post_disp_{c}"], h[f"{q}_{c}"], rate)
        keep = (f > 0.2) & (f <= 25)
        ax.semilogy(f[keep], mag[keep], lw=0.8, label=label)

    title_text = title
    return [
        figure("time_histories", "time histories",
               (("body_accel", "body accel [m/s$^2$]", 1.0), ("deflection", "deflection [mm]", 1e3),
                ("tyre_load", "tyre load [N]", 1.0), ("post_disp", "post [mm]", 1e3)),
               9, time_history, "t [s]", sharex=True),
        figure("psd", "PSD",
               (("body_accel", "body accel PSD [(m/s$^2$)$^2$/Hz]", 1.0), ("tyre_load", "tyre load PSD [N$^2$/Hz]", 1.0)),
               7, spectrum, "f [Hz]", xlim=(0, 25)),
        # amplitude-frequency response post -> body acceleration
        figure("response", "amplitude-frequency response", (("body_accel", "|H| [(m/s$^2$)/m]", 1.0),),
               4, post_to_body, "f [Hz]", title=lambda c: f"{c}: post -> body accel"),
    ]


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
