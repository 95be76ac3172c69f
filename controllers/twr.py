"""Time waveform replication (drive-file iteration) math: FRF estimate, regularised inverse,
drive correction. Pure numpy/scipy; no I/O, no rig imports.

Notation: m drive channels u (the post displacements), p response channels y (accelerations,
deflections, tyre loads), sampled at ``rate`` Hz. Arrays of time histories are (n, channels).

- :func:`estimate_frf` : the H1 estimate H(f) = Gyu(f) Guu(f)^-1 (p x m per frequency) from
  Welch-averaged cross-spectra (Hann window, 50 % overlap), with the ordinary coherence of each
  output/input pair and the multiple coherence of each output. The spectral sums are kept so
  that later data (each iteration's drive and response) can be added (:meth:`Frf.merged`).
- :func:`regularised_inverse` : per frequency, the pseudo-inverse of H by truncated SVD
  (singular values below ``threshold`` x the largest are dropped) or Tikhonov
  (H^H (H H^H + (threshold s_max)^2 I)^-1), zero outside the band, raised-cosine taper at the
  band edges. Rank-deficient H (body acceleration at four corners: three rigid-body motions,
  so the fourth, warp, singular value is ~0) is handled by the threshold: TSVD drops the warp
  direction (minimum-norm drive, no warp in the drive from the body channels).
- :func:`apply_inverse` : filter a (n, p) signal through an (f, m, p) frequency response by FFT
  on a zero-padded record (no wrap-around), interpolating the response onto the FFT grid.
- :func:`rms_error_pct` : error RMS / target RMS per channel after a zero-phase band-pass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


def band_pass(x: np.ndarray, rate: float, lo: float, hi: float) -> np.ndarray:
    """Zero-phase brick-wall band-pass lo..hi Hz of each column, by FFT on the record padded
    with zeros to twice its length (so no wrap-around between the ends)."""
    x = np.asarray(x, dtype=float)
    squeeze = x.ndim == 1
    if squeeze:
        x = x[:, None]
    n = x.shape[0]
    L = _fft_len(2 * n)
    X = np.fft.rfft(x, L, axis=0)
    f = np.fft.rfftfreq(L, 1.0 / rate)
    X[(f < lo) | (f > hi)] = 0.0
    y = np.fft.irfft(X, L, axis=0)[:n]
    return y[:, 0] if squeeze else y


def rms_error_pct(target: np.ndarray, response: np.ndarray, rate: float, band: tuple[float, float]) -> np.ndarray:
    """Per channel 100 RMS(e) / RMS(target), both band-passed to ``band`` [Hz], e = response - target."""
    t = band_pass(target, rate, *band)
    e = band_pass(np.asarray(response) - np.asarray(target), rate, *band)
    ref = np.sqrt(np.mean(t**2, axis=0))
    return 100.0 * np.sqrt(np.mean(e**2, axis=0)) / np.where(ref > 0, ref, np.nan)


def _fft_len(n: int) -> int:
    from scipy.fft import next_fast_len

    return int(next_fast_len(int(n), real=True))


@dataclass
class Frf:
    """A frequency-response estimate. f (nf,) [Hz]; H (nf, p, m) output/input; Guu (nf, m, m),
    Gyu (nf, p, m), Gyy (nf, p) the averaged spectral sums (unnormalised, over ``averages``
    segments); nperseg the segment length [samples]; rate [Hz]."""

    f: np.ndarray
    H: np.ndarray
    Guu: np.ndarray
    Gyu: np.ndarray
    Gyy: np.ndarray
    averages: int
    nperseg: int
    rate: float

    @property
    def coherence(self) -> np.ndarray:
        """Ordinary coherence |Gyu_ij|^2 / (Gyy_i Guu_jj), (nf, p, m)."""
        guu = np.real(np.einsum("fjj->fj", self.Guu))
        den = self.Gyy[:, :, None] * guu[:, None, :]
        return np.where(den > 0, np.abs(self.Gyu) ** 2 / np.where(den > 0, den, 1.0), 0.0)

    @property
    def multiple_coherence(self) -> np.ndarray:
        """Multiple coherence of each output with all inputs, (H Guy)_ii / Gyy_i, (nf, p)."""
        num = np.real(np.einsum("fpm,fpm->fp", self.H, np.conj(self.Gyu)))
        return np.clip(np.where(self.Gyy > 0, num / np.where(self.Gyy > 0, self.Gyy, 1.0), 0.0), 0.0, 1.0)

    def merged(self, u: np.ndarray, y: np.ndarray) -> Frf:
        """This estimate with the segments of another record (u, y) added to its sums."""
        Guu, Gyu, Gyy, k = _spectral_sums(u, y, self.nperseg)
        return _from_sums(self.f, self.Guu + Guu, self.Gyu + Gyu, self.Gyy + Gyy, self.averages + k,
                          self.nperseg, self.rate)

    def in_band(self, lo: float, hi: float) -> np.ndarray:
        return (self.f >= lo) & (self.f <= hi)


def _segments(x: np.ndarray, nperseg: int) -> np.ndarray:
    n = x.shape[0]
    step = nperseg // 2
    starts = range(0, n - nperseg + 1, step)
    return np.stack([x[s:s + nperseg] for s in starts]) if n >= nperseg else np.empty((0, nperseg, x.shape[1]))


def _spectral_sums(u: np.ndarray, y: np.ndarray, nperseg: int):
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    if y.ndim == 1:
        y = y[:, None]
    if u.shape[0] != y.shape[0]:
        raise ValueError(f"drive and response lengths differ: {u.shape[0]} and {y.shape[0]}")
    w = np.hanning(nperseg + 2)[1:-1]  # periodic-ish Hann without zero end points
    su = _segments(u - u.mean(axis=0), nperseg)
    sy = _segments(y - y.mean(axis=0), nperseg)
    if su.shape[0] == 0:
        raise ValueError(f"record of {u.shape[0]} samples is shorter than one segment of {nperseg}")
    U = np.fft.rfft(su * w[None, :, None], axis=1)  # (k, nf, m)
    Y = np.fft.rfft(sy * w[None, :, None], axis=1)  # (k, nf, p)
    Guu = np.einsum("kfi,kfj->fij", U, np.conj(U))
    Gyu = np.einsum("kfi,kfj->fij", Y, np.conj(U))
    Gyy = np.einsum("kfi,kfi->fi", Y, np.conj(Y)).real
    return Guu, Gyu, Gyy, su.shape[0]


def _from_sums(f, Guu, Gyu, Gyy, k, nperseg, rate) -> Frf:
    m = Guu.shape[1]
    # H1 = Gyu Guu^-1, solved per frequency (Guu Hermitian); guard singular bins (e.g. DC)
    scale = np.maximum(np.real(np.einsum("fjj->f", Guu)) / m, 1e-300)
    reg = 1e-12 * scale[:, None, None] * np.eye(m)[None]
    H = np.swapaxes(np.linalg.solve(np.swapaxes(Guu + reg, 1, 2), np.swapaxes(Gyu, 1, 2)), 1, 2)
    return Frf(f, H, Guu, Gyu, Gyy, k, nperseg, rate)


def estimate_frf(u: np.ndarray, y: np.ndarray, rate: float, resolution_hz: float = 0.125) -> Frf:
    """H1 FRF estimate of y (n, p) on u (n, m) with Hann-windowed segments of
    2^ceil(log2(rate/resolution)) samples (frequency spacing <= resolution_hz), 50 % overlap.
    Needs at least m segments (more for a useful coherence)."""
    if not (resolution_hz > 0 and math.isfinite(resolution_hz)):
        raise ValueError(f"resolution must be > 0 Hz, got {resolution_hz}")
    nperseg = 1 << int(math.ceil(math.log2(rate / resolution_hz)))
    Guu, Gyu, Gyy, k = _spectral_sums(u, y, nperseg)
    m = Guu.shape[1]
    if k < m:
        raise ValueError(f"{k} segments of {nperseg} samples cannot separate {m} inputs: "
                         f"need a record of at least {(m + 1) * nperseg // 2} samples")
    f = np.fft.rfftfreq(nperseg, 1.0 / rate)
    return _from_sums(f, Guu, Gyu, Gyy, k, nperseg, rate)


METHODS = ("tsvd", "tikhonov")


@dataclass
class Inverse:
    """A regularised inverse model: f (nf,) [Hz], Hinv (nf, m, p), rank (nf,) singular values
    kept (TSVD) or above the threshold (Tikhonov), method, threshold, band [Hz]."""

    f: np.ndarray
    Hinv: np.ndarray
    rank: np.ndarray
    singular_values: np.ndarray
    method: str
    threshold: float
    band: tuple[float, float]


def band_window(f: np.ndarray, lo: float, hi: float, taper: float = 0.2) -> np.ndarray:
    """1 inside lo..hi, raised-cosine tapers out to lo (1 - taper) and hi (1 + taper), 0 beyond."""
    w = np.zeros_like(f, dtype=float)
    w[(f >= lo) & (f <= hi)] = 1.0
    if taper > 0:
        a = (f < lo) & (f > lo * (1 - taper))
        w[a] = 0.5 * (1 + np.cos(np.pi * (lo - f[a]) / (lo * taper)))
        b = (f > hi) & (f < hi * (1 + taper))
        w[b] = 0.5 * (1 + np.cos(np.pi * (f[b] - hi) / (hi * taper)))
    return w


def coherence_gate(frf: Frf, min_coherence: float) -> np.ndarray:
    """(nf,) weight: 1 where every output's multiple coherence is at least min_coherence, 0
    elsewhere (the FRF there is mostly noise or nonlinearity; inverting it amplifies that)."""
    return (frf.multiple_coherence.min(axis=1) >= min_coherence).astype(float)


def regularised_inverse(frf: Frf | tuple[np.ndarray, np.ndarray], band: tuple[float, float],
                        method: str = "tsvd", threshold: float = 0.05, taper: float = 0.2,
                        min_coherence: float = 0.0) -> Inverse:
    """Per frequency pseudo-inverse of H (see module doc); ``threshold`` is relative to the
    largest singular value at that frequency. Zero outside the band (with the taper) and,
    for an Frf with min_coherence > 0, where :func:`coherence_gate` is 0."""
    gate = coherence_gate(frf, min_coherence) if (isinstance(frf, Frf) and min_coherence > 0) else None
    f, H = (frf.f, frf.H) if isinstance(frf, Frf) else frf
    if method not in METHODS:
        raise ValueError(f"unknown inverse method {method!r}; expected {' or '.join(METHODS)}")
    if not (0 < threshold < 1):
        raise ValueError(f"threshold must lie in (0, 1), got {threshold}")
    U, s, Vh = np.linalg.svd(H, full_matrices=False)  # H = U diag(s) Vh; (nf,p,k),(nf,k),(nf,k,m)
    smax = s[:, :1]
    if method == "tsvd":
        keep = s > threshold * smax
        sinv = np.where(keep, 1.0 / np.where(s > 0, s, 1.0), 0.0)
        rank = keep.sum(axis=1)
    else:
        lam = threshold * smax
        sinv = s / (s**2 + lam**2)
        rank = (s > lam).sum(axis=1)
    Hinv = np.einsum("fkm,fk,fpk->fmp", np.conj(Vh), sinv, np.conj(U))
    w = band_window(f, band[0], band[1], taper)
    if gate is not None:
        w = w * gate
        rank = np.where(gate > 0, rank, 0)
    Hinv = Hinv * w[:, None, None]
    return Inverse(f, Hinv, rank, s, method, threshold, band)


def apply_inverse(inv: Inverse | tuple[np.ndarray, np.ndarray], x: np.ndarray, rate: float,
                  pad_s: float = 4.0) -> np.ndarray:
    """Filter x (n, p) through the frequency response G (nf, m, p) given on grid f: FFT of x
    zero-padded by pad_s at both ends (the inverse is non-causal: the drive leads the target),
    G interpolated linearly (real and imaginary parts) onto the FFT grid, inverse FFT, the
    n samples aligned with x returned (n, m)."""
    f, G = (inv.f, inv.Hinv) if isinstance(inv, Inverse) else inv
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n, p = x.shape
    if G.shape[2] != p:
        raise ValueError(f"inverse takes {G.shape[2]} channels, signal has {p}")
    pad = int(round(pad_s * rate))
    L = _fft_len(n + 2 * pad)
    xp = np.zeros((L, p))
    xp[pad:pad + n] = x
    X = np.fft.rfft(xp, axis=0)
    ff = np.fft.rfftfreq(L, 1.0 / rate)
    Gi = _interp_complex(ff, f, G)
    U = np.einsum("fmp,fp->fm", Gi, X)
    u = np.fft.irfft(U, L, axis=0)
    return u[pad:pad + n]


def _interp_complex(fnew: np.ndarray, f: np.ndarray, G: np.ndarray) -> np.ndarray:
    flat = G.reshape(G.shape[0], -1)
    re = np.stack([np.interp(fnew, f, flat[:, j].real, left=0.0, right=0.0) for j in range(flat.shape[1])], axis=1)
    im = np.stack([np.interp(fnew, f, flat[:, j].imag, left=0.0, right=0.0) for j in range(flat.shape[1])], axis=1)
    return (re + 1j * im).reshape((fnew.size,) + G.shape[1:])


def end_taper(n: int, rate: float, taper_s: float) -> np.ndarray:
    """Raised-cosine in over the first taper_s and out over the last taper_s (ones between),
    so a corrected drive starts and ends at rest."""
    w = np.ones(n)
    k = int(round(taper_s * rate))
    if k <= 0:
        return w
    k = min(k, n // 2)
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(k) / k))
    w[:k] = ramp
    w[n - k:] = ramp[::-1]
    return w


def correct(drive: np.ndarray, error: np.ndarray, inv: Inverse, rate: float, gain: float,
            taper_s: float = 0.5) -> np.ndarray:
    """Next drive: drive + gain Hinv (target - response), tapered at both ends.
    ``error`` is target - response (n, p); gain in (0, 1]."""
    if not (0 < gain <= 1):
        raise ValueError(f"gain must lie in (0, 1], got {gain}")
    du = apply_inverse(inv, error, rate)
    return (np.asarray(drive) + gain * du) * end_taper(len(drive), rate, taper_s)[:, None]


def initial_drive(target: np.ndarray, inv: Inverse, rate: float, taper_s: float = 0.5) -> np.ndarray:
    """First drive: the inverse model applied to the target, tapered at both ends."""
    return apply_inverse(inv, target, rate) * end_taper(len(target), rate, taper_s)[:, None]


def with_band(inv: Inverse, band: tuple[float, float], taper: float = 0.2) -> Inverse:
    """The same inverse with a narrower band window applied."""
    w = band_window(inv.f, band[0], band[1], taper)
    return replace(inv, Hinv=inv.Hinv * w[:, None, None], band=band)
