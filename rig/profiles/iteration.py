"""Drive-file iteration (time waveform replication) over the rig: identification run, FRF
and inverse (controllers.twr), then drive -> rig -> response -> correction until the target
is met. Every drive plays through the real path (rig.loop.run.execute: bus, plant process, loop,
MCAP log), either on a virtual rig this module starts (one `rig plant` for all runs) or
joined to a bus whose plant someone else started.

Targets: RPC III (rig.profiles.rpc3) or CSV (``t_s`` then one column per channel, SI units), channels
named by their DBC signal (``WHEEL_ACCEL_FL`` ...). Sample k of a target is the response k
samples after the drive's first sample (= row k of the loop's RUN history).
"""
from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache, lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from controllers import twr
from rig import CORNERS, DBC_PATH
from rig.errors import RigError

GROUPS = {"wheel_accel": "WHEEL_ACCEL", "body_accel": "BODY_ACCEL", "deflection": "DEFLECTION",
          "tyre_load": "TYRE_LOAD"}
"""--channels name -> DBC signal prefix; history key = the group name."""
UNITS_SI = {"m/s^2": 1.0, "m/s**2": 1.0, "m/s2": 1.0, "m/s/s": 1.0, "g": 9.80665, "m": 1.0, "mm": 1e-3,
            "n": 1.0, "kn": 1e3, "": 1.0}
SI_UNIT = {"WHEEL_ACCEL": "m/s^2", "BODY_ACCEL": "m/s^2", "DEFLECTION": "m", "TYRE_LOAD": "N"}


class IterationError(RigError):
    """A target, drive or option that iteration cannot use (one line)."""


@cache
def signal_range_si(name: str) -> tuple[float, float, float]:
    """(minimum, maximum, resolution) of a DBC signal in SI units, read from the DBC."""
    from rig.wire.codec import load_database

    db = load_database(DBC_PATH)
    for msg in db.messages:
        for sig in msg.signals:
            if sig.name == name:
                k = UNITS_SI.get((sig.unit or "").lower())
                if k is None:
                    raise IterationError(f"DBC signal {name} has unit {sig.unit!r}, not one iteration knows")
                if sig.minimum is None or sig.maximum is None:
                    raise IterationError(f"DBC signal {name} has no range")
                return float(sig.minimum) * k, float(sig.maximum) * k, abs(float(sig.scale)) * k
    raise IterationError(f"{name} is not a signal of {DBC_PATH.name}")


def split_channel(name: str) -> tuple[str, str]:
    """WHEEL_ACCEL_FL -> (wheel_accel, FL); IterationError for anything else."""
    for group, prefix in GROUPS.items():
        for c in CORNERS:
            if name == f"{prefix}_{c}":
                return group, c
    raise IterationError(f"target channel {name!r} is not a response signal "
                         f"({', '.join(p + '_<FL|FR|RL|RR>' for p in GROUPS.values())})")


@dataclass
class Target:
    """rate [Hz]; data (n, p) in SI; channels (DBC signal names); notes (clipped channels ...)."""

    rate: float
    data: np.ndarray
    channels: list[str]
    source: str = ""
    notes: list[str] = field(default_factory=list)
    clipped: list[str] = field(default_factory=list)


def load_target(path: str | Path, rate: float, group: str | None = None) -> Target:
    """Read a target (.rsp/.drv/.tim RPC III or .csv), keep the channels of ``group`` (all
    response channels when None), convert to SI, resample to ``rate``, report clipped channels."""
    from rig.profiles.rpc3 import is_rpc3_path, read_rpc3

    path = Path(path)
    if is_rpc3_path(path):
        f = read_rpc3(path)
        names, units, data, t_rate = list(f.names), list(f.units), f.data, f.rate_hz
    elif path.suffix.lower() == ".csv":
        names, data, t_rate = _read_csv_target(path)
        units = [SI_UNIT[split_channel(n)[0].upper()] if n in _known() else "" for n in names]
    else:
        raise IterationError(f"target {path}: expected an RPC III file (.rsp .drv .tim) or a .csv")
    if group is not None and group not in GROUPS:
        raise IterationError(f"--channels {group!r}: expected one of {', '.join(GROUPS)}")
    keep = []
    for i, n in enumerate(names):
        g, _ = split_channel(n)
        if group is None or g == group:
            keep.append(i)
    if not keep:
        raise IterationError(f"target {path} has no {group} channel (channels: {', '.join(names)})")
    cols = []
    for i in keep:
        k = UNITS_SI.get(units[i].strip().lower())
        if k is None:
            raise IterationError(f"target {path}: channel {names[i]} has unit {units[i]!r} "
                                 f"(expected {SI_UNIT[GROUPS[split_channel(names[i])[0]]]})")
        cols.append(data[:, i] * k)
    x = np.column_stack(cols)
    chans = [names[i] for i in keep]
    if len(set(chans)) != len(chans):
        raise IterationError(f"target {path} names a channel twice ({', '.join(chans)})")
    if abs(t_rate - rate) > 1e-6 * rate:
        from scipy.signal import resample

        n_new = int(round(x.shape[0] * rate / t_rate))
        x = resample(x, n_new, axis=0)
    target = Target(rate, x, chans, str(path))
    for j, c in enumerate(chans):
        lo, hi, res = signal_range_si(c)
        at = np.flatnonzero((x[:, j] >= hi - res) | (x[:, j] <= lo + res))
        if at.size:
            target.clipped.append(c)
            target.notes.append(f"target channel {c} reaches its signal range {lo:g}..{hi:g} "
                                f"{SI_UNIT[c.rsplit('_', 1)[0]]} at {at.size} samples (first t={at[0] / rate:.3f} s): "
                                f"clipped, the error there is not meaningful")
    return target


@lru_cache(maxsize=1)
def _known() -> frozenset:
    return frozenset(f"{p}_{c}" for p in GROUPS.values() for c in CORNERS)


def _read_csv_target(path: Path):
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    except OSError as exc:
        raise IterationError(f"cannot read target {path}: {exc.strerror or exc}") from None
    if len(lines) < 3:
        raise IterationError(f"target {path}: needs a header and at least 2 rows")
    header = [h.strip() for h in next(csv.reader([lines[0]]))]
    if header[0] != "t_s" or len(header) < 2:
        raise IterationError(f"target {path} line 1: header must be t_s then channel names (WHEEL_ACCEL_FL ...)")
    try:
        rows = np.array([[float(v) for v in next(csv.reader([ln]))] for ln in lines[1:]])
    except ValueError:
        raise IterationError(f"target {path}: a value is not a number") from None
    if rows.ndim != 2 or rows.shape[1] != len(header) or not np.isfinite(rows).all():
        raise IterationError(f"target {path}: every row needs {len(header)} finite numbers")
    dt = np.diff(rows[:, 0])
    if not (dt > 0).all() or np.ptp(dt) > 1e-6 * dt.mean() + 1e-9:
        raise IterationError(f"target {path}: t_s must increase uniformly")
    return header[1:], rows[:, 1:], 1.0 / dt.mean()


def save_target_csv(path: str | Path, rate: float, data: np.ndarray, channels: list[str]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as fh:
        fh.write("t_s," + ",".join(channels) + "\n")
        for k in range(data.shape[0]):
            fh.write(f"{k / rate!r}," + ",".join(repr(float(v)) for v in data[k]) + "\n")
    return path


def save_responses_rsp(path: str | Path, rate: float, data: np.ndarray, channels: list[str]) -> Path:
    from rig.profiles.rpc3 import write_rpc3

    return write_rpc3(path, data, 1.0 / rate, channels, [SI_UNIT[c.rsplit("_", 1)[0]] for c in channels],
                      time_type="RESPONSE")


# ---------------------------------------------------------------------------------------
# the rig: one plant for every run (or a bus someone else's plant is on)
# ---------------------------------------------------------------------------------------

@dataclass
class RigSettings:
    plant: str = "full"
    controller: str = "passive"
    current_a: float | None = 0.0
    bus: str | None = None
    rate: float = 500.0
    clock: str = "lockstep"
    damper: str = "automotive"
    plant_config: str | None = None
    plant_seed: int | None = None
    live_port: int | None = None
    """Serve each run's log to Foxglove on this port (rig.logs.live; 0: a free port, found at
    the first run and kept for the others, so a client reconnects to the same address)."""


class RigSession:
    """Runs drives on the rig. Without ``bus`` it starts one virtual plant (rig.plant.process)
    for all its runs and ends it on close; with ``bus`` it joins that bus and leaves its plant."""

    def __init__(self, settings: RigSettings, say: Callable[[str], None] = lambda m: None):
        self.s = settings
        self.say = say
        self.plant: Any = None  # the PlantProcess started here, if any
        self.bus_spec = settings.bus
        self.runs: list[dict] = []

    def __enter__(self) -> RigSession:
        if self.s.bus is None:
            from rig.plant.process import PlantProcess

            self.say(f"starting virtual plant ({self.s.plant}, {self.s.clock})")
            self.plant = PlantProcess(self.s.plant, self.s.clock, rate=self.s.rate, config=self.s.plant_config,
                                      seed=self.s.plant_seed).start()
            self.bus_spec = self.plant.bus_spec
        return self

    def __exit__(self, *exc) -> None:
        if self.plant is not None:
            self.plant.stop()
            self.plant = None

    def active_corners(self) -> tuple[str, ...]:
        from rig.loop.run import PLANT_CORNERS

        return PLANT_CORNERS[self.s.plant]

    def run(self, drive_file: Path, log: Path | None, on_step=None) -> tuple[dict, dict]:
        """Play a drive file; (summary, RUN history). RigError if the run did not complete."""
        from rig.loop.run import RunConfig, execute

        if self.plant is not None and self.plant.alive():
            raise RigError(self.plant.alive())
        law = {}
        if self.s.controller == "passive" and self.s.current_a is not None:
            law["current_a"] = self.s.current_a
        cfg = RunConfig(controller=self.s.controller, profile=str(drive_file), duration=None, plant=self.s.plant,
                        clock=self.s.clock, bus=self.bus_spec, log=str(log) if log else None, rate=self.s.rate,
                        damper=self.s.damper, law_options=law, live_port=self.s.live_port)
        history: dict = {}
        first = not self.runs

        def progress(message: str) -> None:  # of the run's lines, only where its live view is (once)
            if first and message.startswith("live view"):
                self.say(message)

        bar = None

        def step(k: int, n: int) -> None:  # one progress line with the ETA per run (rig.progress)
            nonlocal bar
            if bar is None:
                from rig.progress import job

                bar = job("rig iterate", total=(n - 1) / self.s.rate, unit="s", what=drive_file.name)
            bar.update(k / self.s.rate)

        try:
            summary = execute(cfg, progress, on_step or step, history_out=history)
        finally:
            if bar is not None:
                bar.close()
        self.runs.append(summary)
        if summary.get("live") and self.s.live_port == 0:
            self.s.live_port = summary["live"]["port"]  # the next runs serve where this one did
        if summary["exit_reason"] != "completed":
            raise RigError(f"run of {drive_file.name} ended {summary['exit_reason']}: {summary['message']}")
        return summary, history


def responses(history: dict, channels: list[str], n: int) -> np.ndarray:
    """(n, p) response columns of the RUN history (row k = k samples after the drive's start)."""
    cols = []
    for c in channels:
        g, corner = split_channel(c)
        v = np.asarray(history[f"{g}_{corner}"], dtype=float)
        if v.size < n:
            raise RigError(f"run recorded {v.size} samples of {c}, the drive has {n}")
        cols.append(v[:n])
    return np.column_stack(cols)


# ---------------------------------------------------------------------------------------
# drive checks
# ---------------------------------------------------------------------------------------

def limit_drive(x: np.ndarray, rate: float, limits, policy: str, label: str,
                say: Callable[[str], None]) -> tuple[np.ndarray, float]:
    """Check a drive (n, 4) [m] against the post limits with rig.profiles.drive.check_limits (what
    `rig profile` does). Breaks a limit: policy 'scale' scales it down to the tightest limit
    (with a line saying which and by how much), 'refuse' raises IterationError. Returns
    (drive, scale factor)."""
    from rig.errors import ProfileError
    from rig.profiles.drive import DriveProfile, PostLimits, check_limits

    limits = limits or PostLimits()
    prof = DriveProfile(rate, x, {"name": label})
    try:
        check_limits(prof, limits)
        return x, 1.0
    except ProfileError as exc:
        if policy == "refuse":
            raise IterationError(f"{label} refused: {exc}") from None
        peaks = prof.peaks()
        ratio = max(max(p["disp_m"] / limits.stroke_m, p["vel_mps"] / limits.velocity_mps,
                        p["acc_mps2"] / limits.acceleration_mps2) for p in peaks.values())
        k = 0.98 / ratio
        say(f"{label} scaled by {k:.3f}: {exc}")
        y = x * k
        check_limits(DriveProfile(rate, y, {"name": label}), limits)
        return y, k


# ---------------------------------------------------------------------------------------
# the iteration
# ---------------------------------------------------------------------------------------

@dataclass
class IterateOptions:
    """Settings of one drive-file iteration (`rig iterate`'s options)."""

    iterations: int = 8
    """Iteration limit."""
    tolerance_pct: float = 5.0
    """Stop when every channel's RMS error is at most this [%] of its target's RMS."""
    gain: float = 0.7
    """Correction gain in (0, 1]."""
    method: str = "tsvd"
    """Regularised inverse per frequency: ``tsvd`` (truncated SVD) or ``tikhonov``."""
    threshold: float = 0.05
    """Inverse threshold relative to the largest singular value."""
    band: tuple[float, float] = (1.5, 20.0)
    """Band of the inverse model [Hz] (raised-cosine taper beyond it)."""
    error_band: tuple[float, float] = (0.5, 20.0)
    """Band of the RMS error [Hz]."""
    resolution_hz: float = 0.125
    """Frequency resolution of the FRF estimate [Hz]."""
    ident_duration_s: float = 60.0
    """Identification drive length [s]."""
    ident_amplitude_m: float = 0.005
    """Identification drive RMS displacement [m]."""
    ident_shape: str = "velocity"
    """Identification spectrum: ``velocity`` (flat velocity PSD, road-like) or ``displacement``."""
    min_coherence: float = 0.5
    """The inverse is zero where any channel's multiple coherence is below this."""
    ident_band: tuple[float, float] = (0.5, 25.0)
    """Band of the identification drive [Hz]."""
    ident_seed: int = 11
    """RNG seed of the identification drive."""
    update_model: bool = False
    """Add each iteration's drive and response to the FRF estimate and re-invert."""
    on_limit: str = "scale"
    """A drive that breaks a post limit: ``scale`` it down or ``refuse`` (stop)."""
    taper_s: float = 0.5
    """Length of the taper at both ends of every drive [s]."""
    drive: str | None = None
    """Start from this drive file (.rsp or .csv) instead of the target through the inverse."""
    log: bool = True
    """Write the MCAP log of every run (identification and iterations)."""
    ident_from_log: bool = False
    """Read the identification samples back from its MCAP log instead of the loop's record."""


def identify(session: RigSession, channels: list[str], opts: IterateOptions, out: Path,
             say: Callable[[str], None]) -> tuple[twr.Frf, dict]:
    """Random drive on the active posts (uncorrelated, opts.ident_band, peak amplitude
    opts.ident_amplitude_m, checked against the post limits), played through the rig and
    logged; the FRF from the log."""
    from rig.logs.report import history_from_log, report_keys
    from rig.logs.scan import read_columns
    from rig.profiles.drive import DriveProfile, make_profile, save_drive_file

    rate = session.s.rate
    active = session.active_corners()
    prof = make_profile("random", duration=opts.ident_duration_s, rate=rate, seed=opts.ident_seed,
                        amplitude_m=opts.ident_amplitude_m, amplitude_kind="rms", shape=opts.ident_shape,
                        f_lo_hz=opts.ident_band[0], f_hi_hz=opts.ident_band[1])
    x = prof.x.copy()
    for i, c in enumerate(CORNERS):
        if c not in active:
            x[:, i] = 0.0
    prof = DriveProfile(rate, x, dict(prof.metadata, name="identification"))
    path = save_drive_file(prof, out / "identification_drive.rsp")
    log = out / "identification.mcap" if opts.log else None
    say(f"identification: random {opts.ident_band[0]:g}-{opts.ident_band[1]:g} Hz ({opts.ident_shape} shape), "
        f"{opts.ident_amplitude_m * 1e3:g} mm RMS, {opts.ident_duration_s:g} s on {', '.join(active)}")
    t0 = time.perf_counter()
    _summary, history = session.run(path, log)
    wall = time.perf_counter() - t0
    if opts.ident_from_log and log is not None:  # the same samples, read back from the MCAP log
        history = history_from_log(read_columns(log, ("sample", "command", "force"), keys=report_keys()))
    n = len(history["t"])
    u = np.column_stack([np.asarray(history[f"drive_{c}"]) for c in active])
    y = responses(history, channels, n)
    frf = twr.estimate_frf(u, y, rate, opts.resolution_hz)
    band = frf.in_band(*opts.error_band)
    coh = frf.multiple_coherence[band]
    info = {"duration_s": prof.duration_s, "amplitude_rms_m": opts.ident_amplitude_m, "shape": opts.ident_shape,
            "band_hz": list(opts.ident_band), "peaks": prof.peaks(),
            "samples": n, "averages": frf.averages, "resolution_hz": float(frf.f[1]), "wall_time_s": round(wall, 3),
            "multiple_coherence": {c: {"median": round(float(np.median(coh[:, j])), 4),
                                       "min": round(float(coh[:, j].min()), 4),
                                       "p10": round(float(np.percentile(coh[:, j], 10)), 4)}
                                   for j, c in enumerate(channels)},
            "log": str(log) if log else None, "drive": str(path)}
    return frf, info


def run_iteration(target: Target, settings: RigSettings, opts: IterateOptions, out: Path,
                  say: Callable[[str], None] = lambda m: None,
                  on_iteration: Callable[[dict], None] | None = None) -> dict:
    """The whole job (module doc); returns the result dict `rig iterate --json` prints."""
    from rig.profiles.drive import DriveProfile, PostLimits, load_drive_file, save_drive_file

    if not (0 < opts.gain <= 1):
        raise IterationError(f"--gain must lie in (0, 1], got {opts.gain:g}")
    if opts.iterations < 1:
        raise IterationError(f"--iterations must be >= 1, got {opts.iterations}")
    if not (opts.tolerance_pct > 0):
        raise IterationError(f"--tolerance must be > 0 %, got {opts.tolerance_pct:g}")
    if opts.on_limit not in ("scale", "refuse"):
        raise IterationError(f"--on-limit must be scale or refuse, got {opts.on_limit!r}")
    out.mkdir(parents=True, exist_ok=True)
    rate = settings.rate
    from rig.loop.run import PLANT_CORNERS

    active = PLANT_CORNERS[settings.plant]
    bad = [c for c in target.channels if split_channel(c)[1] not in active]
    if bad:
        raise IterationError(f"target channel(s) {', '.join(bad)} are not measured on the {settings.plant} plant "
                             f"(corners {', '.join(active)})")
    act_idx = [CORNERS.index(c) for c in active]
    n = target.data.shape[0]
    limits = PostLimits()
    result: dict = {"target": target.source, "channels": target.channels, "plant": settings.plant,
                    "controller": settings.controller, "current_a": settings.current_a if settings.controller == "passive" else None,
                    "rate_hz": rate, "samples": n, "duration_s": (n - 1) / rate, "tolerance_pct": opts.tolerance_pct,
                    "gain": opts.gain, "inverse": {"method": opts.method, "threshold": opts.threshold,
                                                   "band_hz": list(opts.band)},
                    "error_band_hz": list(opts.error_band), "notes": list(target.notes), "clipped": target.clipped,
                    "iterations": [], "converged": False, "out": str(out)}
    for note in target.notes:
        say(note)
    with RigSession(settings, say) as session:
        result["bus"] = session.bus_spec
        frf, ident = identify(session, target.channels, opts, out, say)
        result["identification"] = ident
        say(f"identification: {ident['averages']} averages at {ident['resolution_hz']:.3f} Hz, multiple coherence "
            + ", ".join(f"{c} {v['median']:.3f} (min {v['min']:.3f})" for c, v in ident["multiple_coherence"].items()))
        t0 = time.perf_counter()
        inv = twr.regularised_inverse(frf, opts.band, opts.method, opts.threshold, min_coherence=opts.min_coherence)
        inv_s = time.perf_counter() - t0
        inband = frf.in_band(*opts.band)
        result["inverse"].update(seconds=round(inv_s, 4), rank_min=int(inv.rank[inband].min()),
                                 rank_max=int(inv.rank[inband].max()))
        say(f"inverse: {opts.method} threshold {opts.threshold:g} x s_max, band {opts.band[0]:g}-{opts.band[1]:g} Hz, "
            f"gated where multiple coherence < {opts.min_coherence:g} ({int((inv.rank[inband] == 0).sum())} of "
            f"{int(inband.sum())} bins), "
            f"rank {int(inv.rank[inband].min())}..{int(inv.rank[inband].max())} of {min(len(active), len(target.channels))}, "
            f"{inv_s * 1e3:.0f} ms")
        plot_frf(frf, inv, target.channels, active, out / "frf.png")
        if opts.drive:
            start = load_drive_file(opts.drive)
            if start.rate_hz != rate:
                start = start.resample(rate)
            x = np.zeros((n, 4))
            m = min(n, start.n)
            x[:m] = start.x[:m]
            drive = x[:, act_idx]
            say(f"starting from drive {opts.drive}")
        else:
            drive = twr.initial_drive(target.data, inv, rate, opts.taper_s)
        history_best: Any = None  # (y, full, worst error, iteration) of the best so far
        for it in range(1, opts.iterations + 1):
            full = np.zeros((n, 4))
            full[:, act_idx] = drive
            full, k = limit_drive(full, rate, limits, opts.on_limit, f"drive {it}", say)
            drive = full[:, act_idx]
            path = save_drive_file(DriveProfile(rate, full, {"name": f"drive_{it:02d}"}), out / f"drive_{it:02d}.rsp")
            t0 = time.perf_counter()
            try:
                _summary, history = session.run(path, out / f"iteration_{it:02d}.mcap" if opts.log else None)
            except RigError as exc:
                if history_best is None:
                    raise
                result["stopped"] = f"iteration {it}: {exc}"
                say(f"stopped: {result['stopped']}; keeping the best drive so far")
                break
            run_s = time.perf_counter() - t0
            y = responses(history, target.channels, n)
            err = twr.rms_error_pct(target.data, y, rate, opts.error_band)
            t1 = time.perf_counter()
            row = {"iteration": it, "rms_error_pct": {c: round(float(e), 3) for c, e in zip(target.channels, err)},
                   "scaled": round(k, 4) if k != 1.0 else None, "run_wall_s": round(run_s, 3),
                   "drive": str(path)}
            result["iterations"].append(row)
            if history_best is None or float(np.max(err)) <= history_best[2]:
                history_best = (y, full, float(np.max(err)), it)
            if on_iteration:
                on_iteration(row)
            if np.all(err <= opts.tolerance_pct):
                result["converged"] = True
                row["update_s"] = 0.0
                break
            if it == opts.iterations:
                break
            if opts.update_model:
                frf = frf.merged(drive, y)
                inv = twr.regularised_inverse(frf, opts.band, opts.method, opts.threshold, min_coherence=opts.min_coherence)
            drive = twr.correct(drive, target.data - y, inv, rate, opts.gain, opts.taper_s)
            row["update_s"] = round(time.perf_counter() - t1, 3)
    y, full, _, best_it = history_best
    result["final_iteration"] = best_it  # the drive with the smallest worst-channel error
    final = DriveProfile(rate, full, {"name": "drive_final", "iteration": best_it})
    result["drive_final"] = str(save_drive_file(final, out / "drive_final.rsp"))
    save_drive_file(final, out / "drive_final.csv")
    result["response_final"] = str(save_responses_rsp(out / "response_final.rsp", rate, y, target.channels))
    result["final_rms_error_pct"] = result["iterations"][best_it - 1]["rms_error_pct"]
    result["drive_peaks"] = final.peaks()
    plot_iterations(result, target, y, out / "iterations.png")
    result["plots"] = [str(out / "frf.png"), str(out / "iterations.png")]
    return result


# ---------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------

def plot_frf(frf: twr.Frf, inv: twr.Inverse, channels: list[str], inputs, path: Path) -> None:
    """Magnitude, phase and coherence of every output/input pair on log frequency, with the
    singular values and the threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    band = (frf.f >= 0.3) & (frf.f <= 40)
    f = frf.f[band]
    fig, axes = plt.subplots(4, 1, figsize=(10, 12), sharex=True)
    for i, c in enumerate(channels):
        for j, corner in enumerate(inputs):
            lw = 1.4 if c.endswith(corner) else 0.6
            lab = f"{c} / post {corner}"
            axes[0].loglog(f, np.abs(frf.H[band, i, j]), lw=lw, label=lab)
            axes[1].semilogx(f, np.degrees(np.unwrap(np.angle(frf.H[band, i, j]))), lw=lw)
            axes[2].semilogx(f, frf.coherence[band, i, j], lw=lw)
    for i in range(len(channels)):
        axes[2].semilogx(f, frf.multiple_coherence[band, i], "k--", lw=0.8)
    s = inv.singular_values[band]
    for k in range(s.shape[1]):
        axes[3].loglog(f, s[:, k], lw=1.0, label=f"s{k + 1}")
    axes[3].loglog(f, inv.threshold * s[:, 0], "k:", lw=1.0, label=f"threshold {inv.threshold:g} s1")
    axes[0].set_ylabel("|H| [SI / m]")
    axes[1].set_ylabel("phase [deg]")
    axes[2].set_ylabel("coherence (-- multiple)")
    axes[2].set_ylim(0, 1.05)
    axes[3].set_ylabel("singular values")
    axes[3].set_xlabel("f [Hz]")
    axes[0].set_title(f"H1 FRF, {frf.averages} averages, df {frf.f[1]:.3f} Hz; inverse {inv.method}", fontsize=9)
    axes[0].legend(fontsize=5, ncol=4)
    axes[3].legend(fontsize=7)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_iterations(result: dict, target: Target, y: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(10, 8))
    its = [r["iteration"] for r in result["iterations"]]
    for c in target.channels:
        axes[0].semilogy(its, [r["rms_error_pct"][c] for r in result["iterations"]], "o-", label=c)
    axes[0].axhline(result["tolerance_pct"], color="k", ls=":", label="tolerance")
    axes[0].set_xlabel("iteration")
    axes[0].set_ylabel(f"RMS error % ({result['error_band_hz'][0]:g}-{result['error_band_hz'][1]:g} Hz)")
    axes[0].legend(fontsize=7)
    axes[0].grid(True, which="both", alpha=0.3)
    t = np.arange(target.data.shape[0]) / target.rate
    axes[1].plot(t, target.data[:, 0], "k", lw=0.8, label=f"target {target.channels[0]}")
    axes[1].plot(t, y[:, 0], "r", lw=0.6, alpha=0.8, label="response (last iteration)")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(fontsize=7)
    axes[1].grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def drive_vs_road(drive: np.ndarray, road: np.ndarray, rate: float, band=(2.0, 20.0)) -> dict:
    """Per post: band-limited RMS difference / band-limited road RMS [%], and peak ratio."""
    d = twr.band_pass(drive, rate, *band)
    r = twr.band_pass(road, rate, *band)
    out = {}
    for i, c in enumerate(CORNERS[:drive.shape[1]]):
        ref = math.sqrt(float(np.mean(r[:, i] ** 2)))
        out[c] = {"rms_diff_pct": round(100 * math.sqrt(float(np.mean((d[:, i] - r[:, i]) ** 2))) / ref, 2) if ref else None,
                  "peak_ratio": round(float(np.abs(drive[:, i]).max() / np.abs(road[:, i]).max()), 3)}
    return out
