"""Run metrics per corner (Tables 4.6-4.9): RMS and peak of body acceleration [m/s^2],
suspension deflection [m] and dynamic tyre load [N], settling time [s] for a bump, and the
spectral helpers the report plots (PSD, amplitude-frequency response post -> body accel).

Inputs are plain arrays of the RUN samples (rig.loop.shell.LoopResult.history or a log read by
rig.logs.report), sampled at ``rate`` [Hz]. Pure functions, numpy/scipy only.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from rig import CORNERS

QUANTITIES = ("body_accel", "deflection", "tyre_load")
Series = Sequence[float] | np.ndarray
"""A signal: a list of floats (a loop's history) or a numpy array (a log read back)."""
UNITS = {"body_accel": "m/s^2", "deflection": "m", "tyre_load": "N", "post_disp": "m"}
SETTLE_FRACTION = 0.05
"""Settling: the response stays within this fraction of its peak magnitude afterwards."""


def rms(x: Series) -> float:
    """Root mean square of the dynamic part (mean removed)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean((a - a.mean()) ** 2)))


def peak(x: Series) -> float:
    """Largest magnitude of the dynamic part (mean of the first 5 % removed: the static rest)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return float("nan")
    ref = a[: max(1, a.size // 20)].mean()
    return float(np.max(np.abs(a - ref)))


def onset_index(post: Series, threshold: float = 0.5e-3) -> int | None:
    """First sample where the post has moved more than ``threshold`` [m] from its start."""
    p = np.asarray(post, dtype=float)
    if p.size == 0:
        return None
    moved = np.nonzero(np.abs(p - p[0]) > threshold)[0]
    return int(moved[0]) if moved.size else None


def settling_time(x: Series, post: Series, rate: float,
                  fraction: float = SETTLE_FRACTION) -> float | None:
    """Time [s] from the post's onset until |x| stays within a band: ``fraction`` of its peak,
    or 1.5x the residual of the last 0.5 s if that is larger (a damper's Coulomb friction
    leaves a small limit cycle that never decays). Table 4.6; None when the post never moves."""
    a = np.asarray(x, dtype=float)
    k0 = onset_index(post)
    if k0 is None or a.size == 0:
        return None
    ref = a[: max(1, k0)].mean() if k0 > 0 else a[0]
    dev = np.abs(a - ref)
    pk = dev[k0:].max()
    if pk == 0.0:
        return 0.0
    tail = dev[-max(1, int(0.5 * rate)):]
    band = max(fraction * pk, 1.5 * float(tail.max()))
    above = np.nonzero(dev[k0:] > band)[0]
    return float((above[-1] + 1) / rate) if above.size else 0.0


def corner_metrics(history: Mapping[str, Series], rate: float, bump: bool = False,
                   corners: Sequence[str] = CORNERS) -> dict[str, dict[str, float | None]]:
    """Per corner: ``<q>_rms``, ``<q>_peak`` (q in QUANTITIES) and, for a bump,
    ``<q>_settling_s``. Corners whose post never moves and body stays still are skipped."""
    out: dict[str, dict[str, float | None]] = {}
    for c in corners:
        post = history.get(f"post_disp_{c}", [])
        if len(post) == 0:
            continue
        m: dict[str, float | None] = {}
        for q in QUANTITIES:
            x = history.get(f"{q}_{c}", [])
            m[f"{q}_rms"] = _round(rms(x))
            m[f"{q}_peak"] = _round(peak(x))
            if bump:
                m[f"{q}_settling_s"] = _round(settling_time(x, post, rate))
        m["post_rms"] = _round(rms(post))
        out[c] = m
    return out


def _round(v: float | None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(f"{v:.6g}")


def active_corners(history: Mapping[str, Series]) -> list[str]:
    """Corners whose post moved (a quarter plant drives one corner)."""
    out = []
    for c in CORNERS:
        p = np.asarray(history.get(f"post_disp_{c}", []), dtype=float)
        if p.size and np.ptp(p) > 1e-4:
            out.append(c)
    return out


def psd(x: Series, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD (f [Hz], PSD [unit^2/Hz]) with ~0.25 Hz resolution (4 s segments)."""
    a = np.asarray(x, dtype=float)
    nper = int(min(len(a), max(64, 4 * rate)))
    # imported here, not at module level: scipy.signal costs every CLI command ~60 MB and seconds
    from scipy import signal as sps

    return sps.welch(a - a.mean(), fs=rate, nperseg=nper)


def response(post: Series, accel: Series, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude-frequency response post displacement -> body acceleration, H1 estimate
    |S_xy / S_xx| [(m/s^2)/m] over f [Hz]. NaN where the post hardly moves (S_xx below 1e-4 of
    its peak, e.g. above a band-limited drive's 20 Hz): there the ratio is noise over noise."""
    x = np.asarray(post, dtype=float)
    y = np.asarray(accel, dtype=float)
    nper = int(min(len(x), max(64, 4 * rate)))
    from scipy import signal as sps

    f, sxx = sps.welch(x - x.mean(), fs=rate, nperseg=nper)
    _, sxy = sps.csd(x - x.mean(), y - y.mean(), fs=rate, nperseg=nper)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.abs(sxy) / sxx
    h[sxx < 1e-4 * sxx.max()] = np.nan
    return f, h


class RunningMetrics:
    """The rms and peak figures of :func:`corner_metrics` from running sums, for runs too long
    to keep a per-sample history (8 floats per corner and sample as Python lists: about 2 GB
    an hour at 500 Hz). Memory is constant. ``rms`` is exact (Welford's mean and variance);
    ``peak`` is exact against a reference taken over the first 5 % of the *expected* sample
    count ``n_expected`` (corner_metrics uses 5 % of the samples the run had: the same for a
    run that played its profile). No settling times (a bump run is short: it keeps its history)."""

    def __init__(self, corners: Sequence[str], n_expected: int):
        self.corners = tuple(corners)
        self.n_ref = max(1, int(n_expected) // 20)
        keys = [f"{q}_{c}" for c in self.corners for q in (*QUANTITIES, "post_disp")]
        self.n = 0
        self._mean = dict.fromkeys(keys, 0.0)
        self._m2 = dict.fromkeys(keys, 0.0)
        self._ref = dict.fromkeys(keys, 0.0)
        self._lo = dict.fromkeys(keys, math.inf)
        self._hi = dict.fromkeys(keys, -math.inf)
        self.keys = keys

    def add(self, values: Mapping[str, float]) -> None:
        """One sample: ``values[key]`` for every key (``body_accel_FL``, ``post_disp_FL``...)."""
        self.n += 1
        n = self.n
        mean, m2, lo, hi = self._mean, self._m2, self._lo, self._hi
        in_ref = n <= self.n_ref
        for k in self.keys:
            x = values[k]
            d = x - mean[k]
            mean[k] += d / n
            m2[k] += d * (x - mean[k])
            if x < lo[k]:
                lo[k] = x
            if x > hi[k]:
                hi[k] = x
            if in_ref:
                self._ref[k] += x

    def result(self) -> dict[str, dict[str, float | None]]:
        if self.n == 0:
            return {}
        nref = min(self.n, self.n_ref)
        out: dict[str, dict[str, float | None]] = {}
        for c in self.corners:
            m: dict[str, float | None] = {}
            for q in QUANTITIES:
                k = f"{q}_{c}"
                ref = self._ref[k] / nref
                m[f"{q}_rms"] = _round(math.sqrt(max(self._m2[k], 0.0) / self.n))
                m[f"{q}_peak"] = _round(max(abs(self._hi[k] - ref), abs(self._lo[k] - ref)))
            m["post_rms"] = _round(math.sqrt(max(self._m2[f"post_disp_{c}"], 0.0) / self.n))
            out[c] = m
        return out
