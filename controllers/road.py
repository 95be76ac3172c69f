"""Road inputs of section 4.2 and 4.4.3: ISO 8608 / GB 7031 grades, PSD conversions,
time-domain generators, the bump of eq. 4.44 and band-limited random noise.

Conventions (SI throughout):

- Spatial frequency n [1/m], temporal frequency f [Hz], angular frequency omega [rad/s],
  speed u [m/s], f = u n.
- Every PSD here is ONE-SIDED, as in ISO 8608 and the chapter: the variance is the integral of
  the PSD over positive frequencies only. ``scipy.signal.welch`` returns the same (its default
  ``return_onesided=True, scaling="density"``).
- Gq(n) [m^3] = m^2 / (1/m); Gq(f) [m^2/Hz]; Gq(omega) of eq. 4.13-4.14 is, numerically, the
  per-Hz one-sided PSD written as a function of omega (that is what makes eq. 4.13 equal
  eq. 4.10 at omega = 2 pi f).
- Generators take a ``numpy.random.Generator`` (or an int seed) so runs are reproducible.

Pure math: no I/O, never imports ``rig`` or ``can``.
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

N0 = 0.1
"""Reference spatial frequency n0 [1/m] (eq. 4.4)."""
W_ISO = 2.0
"""Frequency exponent w (the chapter's p) of every ISO/GB grade (Table 4.1)."""
N_MIN = 0.011
"""Lower end of the statistical band of Table 4.1 [1/m]; also the chapter's cut-off n00 (eq. 4.17)."""
N_MAX = 2.83
"""Upper end of the statistical band of Table 4.1 [1/m]."""

RngLike = np.random.Generator | int | None


@dataclass(frozen=True)
class RoadGrade:
    """One grade of Table 4.1 (ISO 8608 / GB 7031).

    gq_n0_m3: geometric mean of Gq(n0) [m^3] (Table 4.1, column 2).
    lower_m3, upper_m3: the grade's class bounds (ISO 8608: a factor 2 either side of the mean,
    so the mean is their geometric mean; A has no lower bound and H no upper bound in the
    standard, we keep the factor 2 for both to give a finite range).
    sigma_table_m: the RMS Table 4.1 prints for 0.011 < n < 2.83 1/m [m] (column 3).
    """

    name: str
    gq_n0_m3: float
    lower_m3: float
    upper_m3: float
    sigma_table_m: float


# Table 4.1 as printed (Gq(n0) in 1e-6 m^3, sigma in 1e-3 m). OCR note: the chapter's grade
# letters E and H came through as Cyrillic look-alikes and B as a Cyrillic "В"; the numbers
# are intact and agree with sqrt(Gq(n0) n0^2 (1/0.011 - 1/2.83)) to the printed digits, except
# F: 121.80 is 2 x E's rounded 60.90; the closed form gives 121.806 (so 121.81).
_TABLE_4_1 = {
    "A": (16.0, 3.81),
    "B": (64.0, 7.61),
    "C": (256.0, 15.23),
    "D": (1024.0, 30.45),
    "E": (4096.0, 60.90),
    "F": (16384.0, 121.80),
    "G": (65536.0, 243.61),
    "H": (262144.0, 487.22),
}

GRADES: dict[str, RoadGrade] = {
    name: RoadGrade(name, g * 1e-6, g * 0.5e-6, g * 2e-6, s * 1e-3) for name, (g, s) in _TABLE_4_1.items()
}


def grade(name: str) -> RoadGrade:
    """The Table 4.1 grade called ``name`` ('A'..'H', case-insensitive); ValueError otherwise."""
    key = str(name).strip().upper()
    if key not in GRADES:
        raise ValueError(f"unknown road grade {name!r}; expected one of {', '.join(GRADES)}")
    return GRADES[key]


# ---------------------------------------------------------------------------------------
# Frequency-domain models, eq. 4.4-4.14
# ---------------------------------------------------------------------------------------

def gq_spatial(n: np.ndarray | float, gq_n0: float, w: float = W_ISO, n0: float = N0) -> np.ndarray:
    """Displacement PSD Gq(n) = Gq(n0) (n/n0)^-w [m^3], eq. 4.4."""
    n = np.asarray(n, dtype=float)
    return gq_n0 * (n / n0) ** (-w)


def gq_velocity_spatial(n: np.ndarray | float, gq_n0: float, w: float = W_ISO, n0: float = N0) -> np.ndarray:
    """Slope ('velocity') PSD G_q'(n) = (2 pi n)^2 Gq(n) [1/m], eq. 4.6; white for w = 2 (eq. 4.8)."""
    n = np.asarray(n, dtype=float)
    return (2 * np.pi * n) ** 2 * gq_spatial(n, gq_n0, w, n0)


def gq_accel_spatial(n: np.ndarray | float, gq_n0: float, w: float = W_ISO, n0: float = N0) -> np.ndarray:
    """Curvature ('acceleration') PSD G_q''(n) = (2 pi n)^4 Gq(n) [1/m^-1 per m^2], eq. 4.7."""
    n = np.asarray(n, dtype=float)
    return (2 * np.pi * n) ** 4 * gq_spatial(n, gq_n0, w, n0)


def spatial_to_temporal(n: np.ndarray, g_n: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
    """Map a spatial PSD to a temporal one at speed u [m/s]: f = u n, Gq(f) = Gq(n)/u (eq. 4.9).

    Returns (f [Hz], Gq(f) [m^2/Hz]). The variance is preserved: Gq(f) df = Gq(n) dn.
    """
    _check_speed(u)
    return np.asarray(n, float) * u, np.asarray(g_n, float) / u


def temporal_to_spatial(f: np.ndarray, g_f: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`spatial_to_temporal`: n = f/u, Gq(n) = u Gq(f) (eq. 4.9)."""
    _check_speed(u)
    return np.asarray(f, float) / u, np.asarray(g_f, float) * u


def gq_temporal(f: np.ndarray | float, u: float, gq_n0: float, w: float = W_ISO, n0: float = N0) -> np.ndarray:
    """Temporal displacement PSD Gq(f) = Gq(f/u)/u [m^2/Hz]; for w = 2 this is
    Gq(n0) n0^2 u / f^2 (eq. 4.10)."""
    _check_speed(u)
    f = np.asarray(f, dtype=float)
    return gq_spatial(f / u, gq_n0, w, n0) / u


def gq_velocity_temporal(u: float, gq_n0: float, n0: float = N0) -> float:
    """Vertical velocity PSD of a w = 2 road, 4 pi^2 Gq(n0) n0^2 u [m^2/s^2/Hz], white (eq. 4.11)."""
    _check_speed(u)
    return 4 * np.pi**2 * gq_n0 * n0**2 * u


def gq_accel_temporal(f: np.ndarray | float, u: float, gq_n0: float, n0: float = N0) -> np.ndarray:
    """Vertical acceleration PSD of a w = 2 road, 16 pi^4 Gq(n0) n0^2 u f^2 [m^2/s^4/Hz] (eq. 4.12)."""
    _check_speed(u)
    return 16 * np.pi**4 * gq_n0 * n0**2 * u * np.asarray(f, float) ** 2


def gq_omega(omega: np.ndarray | float, u: float, gq_n0: float, omega0: float = 0.0, n0: float = N0) -> np.ndarray:
    """Gq(omega) = (2 pi)^2 Gq(n0) n0^2 u / (omega^2 + omega0^2) (eq. 4.13; with omega0 > 0, eq. 4.14).

    One-sided, per Hz, as a function of omega [rad/s]; omega0 = 2 pi n00 u is the lower cut-off.
    """
    _check_speed(u)
    omega = np.asarray(omega, dtype=float)
    return (2 * np.pi) ** 2 * gq_n0 * n0**2 * u / (omega**2 + omega0**2)


def fwn_target_psd(f: np.ndarray | float, u: float, gq_n0: float, n00: float = N_MIN, n0: float = N0) -> np.ndarray:
    """The filtered white noise's own one-sided PSD [m^2/Hz]: eq. 4.14 at omega = 2 pi f with
    omega0 = 2 pi n00 u. It equals eq. 4.10 times f^2/(f^2 + (n00 u)^2): -3 dB at n = n00."""
    return gq_omega(2 * np.pi * np.asarray(f, float), u, gq_n0, 2 * np.pi * n00 * u, n0)


def sigma_band(gq_n0: float, n_lo: float = N_MIN, n_hi: float = N_MAX, w: float = W_ISO, n0: float = N0) -> float:
    """RMS [m] of a road with Gq(n) = Gq(n0)(n/n0)^-w over n_lo < n < n_hi: sqrt of the
    integral of eq. 4.4 (the band of Table 4.1 by default). Closed form."""
    if not 0 < n_lo < n_hi:
        raise ValueError(f"band must satisfy 0 < n_lo < n_hi, got {n_lo}, {n_hi}")
    if abs(w - 1.0) < 1e-12:
        var = gq_n0 * n0 * math.log(n_hi / n_lo)
    else:
        var = gq_n0 * n0**w * (n_hi ** (1 - w) - n_lo ** (1 - w)) / (1 - w)
    return math.sqrt(var)


# ---------------------------------------------------------------------------------------
# Time-domain generators (section 4.2.2)
# ---------------------------------------------------------------------------------------

def _rng(rng: RngLike) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _check_speed(u: float) -> None:
    if not (np.isfinite(u) and u > 0):
        raise ValueError(f"speed must be a positive number of m/s, got {u}")


def _n_samples(fs: float, duration: float) -> int:
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"sample rate must be positive, got {fs} Hz")
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be positive, got {duration} s")
    return int(round(duration * fs))


def filtered_white_noise(
    gq_n0: float, u: float, fs: float, duration: float, rng: RngLike = None,
    n00: float = N_MIN, n0: float = N0,
) -> np.ndarray:
    """Road displacement q(t) [m] by filtered white noise, eq. 4.17:

        q'(t) = -2 pi n00 u q(t) + 2 pi n0 sqrt(Gq(n0) u) w(t)

    w(t) is zero-mean Gaussian white noise of one-sided PSD S_w = 1 (eq. 4.15), i.e.
    E[w(t) w(s)] = delta(t - s)/2, so that q has exactly the one-sided PSD of eq. 4.14
    (see :func:`fwn_target_psd`). The equation is discretised exactly (zero-order hold of the
    state transition, matched increment variance), and the filter starts from its stationary
    distribution, so there is no start-up transient. Sample k is at t = k/fs.
    """
    _check_speed(u)
    n = _n_samples(fs, duration)
    g = _rng(rng)
    omega0 = 2 * np.pi * n00 * u
    b = 2 * np.pi * n0 * math.sqrt(gq_n0 * u)
    a = math.exp(-omega0 / fs)
    q_intensity = 0.5  # two-sided intensity of w: S_w(one-sided) = 1
    var_stationary = b**2 * q_intensity / (2 * omega0)
    e = g.standard_normal(n) * math.sqrt(var_stationary * (1 - a * a))
    x0 = g.standard_normal() * math.sqrt(var_stationary)
    from scipy import signal  # imported on use: scipy.signal costs 0.4 s at start-up
    y, _ = signal.lfilter([1.0], [1.0, -a], e, zi=[a * x0])
    return y


def harmonic_superposition(
    gq_n0: float, u: float, fs: float, duration: float, rng: RngLike = None,
    n_band: tuple[float, float] = (N_MIN, N_MAX), n_harmonics: int = 200,
    w: float = W_ISO, n0: float = N0,
) -> np.ndarray:
    """Road displacement [m] by harmonic superposition:

        q(s) = sum_i sqrt(2 Gq_i) sin(2 pi n_i s + phi_i),  s = u t,

    over ``n_harmonics`` log-spaced intervals of n_band; Gq_i is the exact integral of eq. 4.4
    over interval i, n_i is drawn uniformly inside it (no artificial periodicity) and phi_i
    uniformly in [0, 2 pi). The variance equals :func:`sigma_band` squared by construction.
    """
    _check_speed(u)
    n = _n_samples(fs, duration)
    g = _rng(rng)
    edges = np.geomspace(n_band[0], n_band[1], n_harmonics + 1)
    var_i = np.array([sigma_band(gq_n0, lo, hi, w, n0) ** 2 for lo, hi in itertools.pairwise(edges)])
    n_i = g.uniform(edges[:-1], edges[1:])
    phi = g.uniform(0.0, 2 * np.pi, n_harmonics)
    amp = np.sqrt(2 * var_i)
    s = u * np.arange(n) / fs
    out = np.zeros(n)
    for start in range(0, n_harmonics, 32):  # chunked to bound memory
        sl = slice(start, start + 32)
        out += (amp[sl, None] * np.sin(2 * np.pi * n_i[sl, None] * s[None, :] + phi[sl, None])).sum(axis=0)
    return out


def inverse_fft_noise(
    psd: Callable[[np.ndarray], np.ndarray], fs: float, duration: float, rng: RngLike = None,
    f_band: tuple[float, float] | None = None, delays_s: tuple[float, ...] | None = None,
) -> np.ndarray:
    """Stationary Gaussian-like noise [unit] with the given one-sided PSD ``psd(f)`` [unit^2/Hz]
    by inverse FFT: every FFT bin k (df = fs/N) inside f_band gets amplitude
    sqrt(2 psd(f_k) df) and a uniform random phase; bins outside get 0. The signal is periodic
    over its length; its variance is sum(psd(f_k) df), i.e. the band integral to O(df).

    With ``delays_s`` it returns one row per delay d, the same realisation x(t - d), delayed
    exactly in the frequency domain (fractional delays included; periodic wrap-around, so make
    the duration exceed the largest delay plus the span you use).
    """
    n = _n_samples(fs, duration)
    if n < 2:
        raise ValueError("inverse FFT needs at least 2 samples")
    g = _rng(rng)
    f = np.fft.rfftfreq(n, 1 / fs)
    df = fs / n
    lo, hi = f_band if f_band is not None else (df, fs / 2)
    if not 0 <= lo < hi:
        raise ValueError(f"frequency band must satisfy 0 <= lo < hi, got {lo}, {hi}")
    mask = (f >= lo) & (f <= hi) & (f > 0)
    amp = np.zeros_like(f)
    amp[mask] = np.sqrt(2 * np.asarray(psd(f[mask]), float) * df)
    if n % 2 == 0:
        amp[-1] = 0.0  # the Nyquist bin cannot hold a sinusoid of random phase
    spec = amp * np.exp(1j * g.uniform(0, 2 * np.pi, f.size)) * (n / 2)
    if delays_s is None:
        return np.fft.irfft(spec, n)
    return np.stack([np.fft.irfft(spec * np.exp(-2j * np.pi * f * d), n) for d in delays_s])


def inverse_fft_road(
    gq_n0: float, u: float, fs: float, duration: float, rng: RngLike = None,
    n_band: tuple[float, float] = (N_MIN, N_MAX), w: float = W_ISO, n0: float = N0,
) -> np.ndarray:
    """Road displacement [m] by inverse FFT of eq. 4.10 over f = u n_band (see
    :func:`inverse_fft_noise`)."""
    _check_speed(u)
    return inverse_fft_noise(lambda f: gq_temporal(f, u, gq_n0, w, n0), fs, duration, rng,
                             (n_band[0] * u, n_band[1] * u))


GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    "filtered_white_noise": filtered_white_noise,
    "harmonic_superposition": harmonic_superposition,
    "inverse_fft": inverse_fft_road,
}
"""Road generators by name; each is ``gen(gq_n0, u, fs, duration, rng) -> q [m]``."""


def band_limited_noise(
    fs: float, duration: float, f_lo: float, f_hi: float, rng: RngLike = None, shape: str = "displacement",
) -> np.ndarray:
    """Unit-variance band-limited random signal, zero phase (brick-wall band by inverse FFT, so no
    filter phase or transient), for the rig's random drive (section 4.4.4: 0.1-20 Hz).

    shape 'displacement': flat displacement PSD over [f_lo, f_hi];
    shape 'velocity': flat velocity PSD (displacement PSD ~ 1/f^2, road-like, eq. 4.11).
    """
    if shape == "displacement":
        psd = lambda f: np.ones_like(f)  # noqa: E731
    elif shape == "velocity":
        psd = lambda f: 1.0 / f**2  # noqa: E731
    else:
        raise ValueError(f"unknown spectrum shape {shape!r}; expected 'displacement' or 'velocity'")
    x = inverse_fft_noise(psd, fs, duration, rng, (f_lo, f_hi))
    sd = float(np.std(x))
    if sd == 0:
        raise ValueError(f"band {f_lo}-{f_hi} Hz holds no FFT bin at {fs} Hz over {duration} s")
    return x / sd


# ---------------------------------------------------------------------------------------
# Bump, eq. 4.44
# ---------------------------------------------------------------------------------------

def bump(t: np.ndarray | float, height: float, length: float, speed: float) -> np.ndarray:
    """Bump road input x0(t) [m], eq. 4.44:

        x0(t) = height/2 (1 - cos(2 pi u t / l))   for 0 <= t <= l/u,  0 otherwise,

    height [m], length l [m], speed u [m/s], t [s] from the bump's start.
    """
    _check_speed(speed)
    if not (length > 0 and np.isfinite(length)):
        raise ValueError(f"bump length must be positive, got {length} m")
    t = np.asarray(t, dtype=float)
    inside = (t >= 0) & (t <= length / speed)
    return np.where(inside, 0.5 * height * (1 - np.cos(2 * np.pi * speed * t / length)), 0.0)


def bump_peaks(height: float, length: float, speed: float) -> dict[str, float]:
    """Analytic peaks of eq. 4.44: displacement h, velocity pi h u / l, acceleration
    2 pi^2 h u^2 / l^2 (SI), and the bump's duration l/u [s]."""
    _check_speed(speed)
    return {
        "displacement_m": abs(height),
        "velocity_mps": math.pi * abs(height) * speed / length,
        "acceleration_mps2": 2 * math.pi**2 * abs(height) * speed**2 / length**2,
        "duration_s": length / speed,
    }


# ---------------------------------------------------------------------------------------
# Checking a generator against its target
# ---------------------------------------------------------------------------------------

def third_octave_edges(lo: float, hi: float) -> np.ndarray:
    """Band edges from lo to hi in (at most) 1/3-octave steps, ending exactly at hi."""
    k = max(1, int(math.ceil(3 * math.log2(hi / lo) - 1e-9)))
    return np.geomspace(lo, hi, k + 1)


def psd_fit_error(
    x: np.ndarray, fs: float, target: Callable[[np.ndarray], np.ndarray], f_band: tuple[float, float],
    nperseg: int | None = None,
) -> dict[str, float]:
    """Compare the Welch PSD (Hann, 50 % overlap) of x with a one-sided target PSD.

    The band is split in 1/3-octave bands; in each the measured power (sum of Welch PSD x df)
    is compared with the target's power on the same bins, as 10 log10(measured/target) [dB].
    Band powers rather than bin values are compared so that line spectra (harmonic
    superposition) are judged fairly. Returns mean |error|, max |error| [dB], the number of
    bands, and the measured and target RMS over the band [unit].
    """
    lo, hi = f_band
    if nperseg is None:
        # at least 4 bins in the lowest 1/3-octave band
        want = 4 * fs / (lo * (2 ** (1 / 3) - 1))
        nperseg = int(min(2 ** math.ceil(math.log2(want)), len(x)))
    from scipy import signal  # imported on use: scipy.signal costs 0.4 s at start-up
    f, pxx = signal.welch(x, fs=fs, nperseg=nperseg)
    df = f[1] - f[0]
    ptar = np.asarray(target(np.where(f > 0, f, np.nan)), float)
    errs = []
    edges = third_octave_edges(lo, hi)
    for a, b in itertools.pairwise(edges):
        sel = (f >= a) & (f < b)
        if not sel.any():
            continue
        errs.append(10 * math.log10(pxx[sel].sum() / ptar[sel].sum()))
    inband = (f >= lo) & (f <= hi)
    errs_a = np.abs(np.array(errs))
    return {
        "mean_abs_db": float(errs_a.mean()),
        "max_abs_db": float(errs_a.max()),
        "bands": len(errs),
        "rms_measured": float(math.sqrt(pxx[inband].sum() * df)),
        "rms_target": float(math.sqrt(np.nansum(ptar[inband]) * df)),
        "nperseg": int(nperseg),
    }


# ---------------------------------------------------------------------------------------
# The road study of `rig design road`
# ---------------------------------------------------------------------------------------

FIT_TOLERANCE_DB = {"mean_abs_db": 0.5, "max_abs_db": 1.5}
"""Stated tolerance of a generator's PSD against its target over 0.011-2.83 1/m, in
1/3-octave band powers (see :func:`psd_fit_error`); what the tests hold every generator to."""


def study_settings(u: float) -> tuple[float, float]:
    """(duration [s], rate [Hz]) for checking generators at speed u: the lowest 1/3-octave band
    of the statistical band gets a bandwidth-time product of 40 (about +-0.7 dB of scatter),
    and the rate is >= 8 times the top frequency u N_MAX (FWN aliasing below 0.1 dB)."""
    _check_speed(u)
    lowest = N_MIN * u * (2 ** (1 / 3) - 1)
    duration = float(math.ceil(40.0 / lowest / 10.0) * 10)
    rate = float(2 ** math.ceil(math.log2(8 * N_MAX * u)))
    return duration, rate


def road_study(grade_name: str, u: float, seed: int | None = 0, duration: float | None = None,
               rate: float | None = None, progress: Callable[[str], None] | None = None,
               keep_signals: bool = False) -> dict:
    """Generate grade ``grade_name`` at speed u [m/s] with every generator and compare each with
    its target PSD over the band of Table 4.1 (f = u * [0.011, 2.83] Hz).

    Targets: eq. 4.10 for harmonic superposition and inverse FFT; for the filtered white noise
    its own first-order spectrum eq. 4.14 (it is not n^-2 below ~2 n00; its error against
    eq. 4.10 is reported too). Returns a JSON-able dict; with keep_signals, also the Welch PSDs
    under key '_psd' (numpy arrays, for plotting).
    """
    g = grade(grade_name)
    d0, r0 = study_settings(u)
    duration = d0 if duration is None else duration
    rate = r0 if rate is None else rate
    band = (N_MIN * u, N_MAX * u)
    rng = np.random.default_rng(seed)
    sigma = sigma_band(g.gq_n0_m3)
    out: dict = {
        "grade": g.name, "speed_mps": u, "seed": seed, "duration_s": duration, "rate_hz": rate,
        "gq_n0_m3": g.gq_n0_m3, "gq_n0_bounds_m3": [g.lower_m3, g.upper_m3], "w": W_ISO,
        "band_per_m": [N_MIN, N_MAX], "band_hz": list(band),
        "rms_table_m": g.sigma_table_m, "rms_analytic_m": sigma,
        "rms_analytic_vs_table_pct": 100 * (sigma / g.sigma_table_m - 1),
        "velocity_psd_m2_per_s2_hz": gq_velocity_temporal(u, g.gq_n0_m3),
        "tolerance_db": dict(FIT_TOLERANCE_DB), "generators": [],
    }
    psds = {}
    eq410 = lambda f: gq_temporal(f, u, g.gq_n0_m3)  # noqa: E731
    for name, gen in GENERATORS.items():
        if progress:
            progress(f"{name}: {duration:g} s at {rate:g} Hz")
        x = gen(g.gq_n0_m3, u, rate, duration, rng)
        if name == "filtered_white_noise":
            target = lambda f: fwn_target_psd(f, u, g.gq_n0_m3)  # noqa: E731
            target_name = "eq. 4.14 (first order, n00 = 0.011 1/m)"
        else:
            target, target_name = eq410, "eq. 4.10"
        e = psd_fit_error(x, rate, target, band)
        entry = {
            "name": name, "target": target_name, "rms_m": float(np.std(x)),
            "rms_band_m": e["rms_measured"], "rms_band_target_m": e["rms_target"],
            "psd_fit_error_db": e["mean_abs_db"], "psd_max_error_db": e["max_abs_db"], "bands": e["bands"],
            "pass": e["mean_abs_db"] <= FIT_TOLERANCE_DB["mean_abs_db"] and e["max_abs_db"] <= FIT_TOLERANCE_DB["max_abs_db"],
        }
        if name == "filtered_white_noise":
            e2 = psd_fit_error(x, rate, eq410, band)
            entry["vs_eq_4_10_error_db"] = e2["mean_abs_db"]
            entry["vs_eq_4_10_max_error_db"] = e2["max_abs_db"]
        out["generators"].append(entry)
        if keep_signals:
            from scipy import signal  # imported on use: scipy.signal costs 0.4 s at start-up
            f, p = signal.welch(x, fs=rate, nperseg=e["nperseg"])
            psds[name] = (f, p)
    out["rms_m"] = sigma
    out["psd_fit_error_db"] = max(gen["psd_fit_error_db"] for gen in out["generators"])
    if keep_signals:
        out["_psd"] = psds
    return out
