"""Drive profiles for the 4 posts: displacement setpoints x0 per corner (FL FR RL RR) in metres.

Entry point for ``rig run`` and ``rig profile``::

    make_profile(name_or_path, duration=None, rate=500.0, seed=None, **options) -> DriveProfile

names: ``bump`` (the rig's default bump), ``chapter-bump`` (the chapter's 0.06 m x 0.1 m at 30 km/h,
which no post can play), ``random`` (band-limited 0.1-20 Hz, section 4.4.4, flat displacement
PSD, 10 mm peak), ``random-road`` (the same band with a road's spectrum: ISO 8608 grade B,
n^-2, at 72 km/h), ``iso-A`` ..
``iso-H`` (ISO 8608 grades, Table 4.1), ``sweep`` (log sine sweep), or a path to a drive file
(CSV, or RPC III .rsp/.drv/.tim: rig.profiles.rpc3).
Every generated profile gets a raised-cosine ramp in and out and is checked against the post
limits (:class:`PostLimits`); a profile that breaks one raises :class:`ProfileError` naming the
limit, the corner and the first time it is broken.
"""
from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from controllers import road
from rig import CORNERS, DBC_PATH
from rig.errors import ConfigError, ProfileError

DEFAULT_RATE_HZ = 500.0
"""Default profile sample rate = the default loop rate of the DBC (2 ms)."""
DEFAULT_RAMP_S = 1.0
CHAPTER_WHEELBASE_M = 1.4 + 1.7
"""Wheelbase a + b of the chapter's Table 4.12 [m] (CG to front axle 1.4 m, to rear axle 1.7 m)."""

# The rig's default bump (eq. 4.44): a 50 mm x 0.5 m hump driven over at 5 km/h. Its 0.36 s
# raised-cosine pulse has its energy at 0-5 Hz, around the body mode (about 1.2 Hz for
# Table 4.5), and asks a post for 0.44 m/s and 7.6 m/s^2 (3.4x and 20x below the limits).
DEFAULT_BUMP = {"height_m": 0.05, "length_m": 0.5, "speed_mps": 5.0 / 3.6}
CHAPTER_BUMP = {"height_m": 0.06, "length_m": 0.1, "speed_mps": 30.0 / 3.6}
"""The chapter's simulated bump (4.4.3.1): peak post velocity pi h u / l = 15.7 m/s."""


@lru_cache(maxsize=1)
def dbc_setpoint_range_m() -> tuple[float, float]:
    """(min, max) of RIG_DRIVE_CMD.POST_SETPOINT_* from the DBC, in metres."""
    import cantools

    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)  # the rig's DBC
    sig = db.get_message_by_name("RIG_DRIVE_CMD").get_signal_by_name(f"POST_SETPOINT_{CORNERS[0]}")
    scale = {"mm": 1e-3, "m": 1.0}.get(sig.unit or "", None)
    if scale is None or sig.minimum is None or sig.maximum is None:
        raise ConfigError(f"RIG_DRIVE_CMD.POST_SETPOINT unit {sig.unit!r} is not a length or it has no range")
    return float(sig.minimum) * scale, float(sig.maximum) * scale


@dataclass(frozen=True)
class PostLimits:
    """What one servo-hydraulic post may be asked for (peak values, SI).

    Defaults are conservative figures for a tyre-coupled 4-post shaker carrying a car:
    stroke +-100 mm (within the DBC setpoint range +-204.8 mm), velocity 1.5 m/s (servo-valve
    flow limit; road simulators are typically built for 1-2 m/s), acceleration 150 m/s^2
    (about 15 g: with ~100 kg of platen and wheel per post, ~15 kN of inertia force, inside a
    25 kN actuator). They are assumptions, not a datasheet: set your rig's figures. With them
    the chapter's random drive (10 mm peak, 0.1-20 Hz flat) asks for <= 1.0 m/s and <= 100 m/s^2
    (40 seeds, 20 and 60 s), i.e. 1.5x margin.
    """

    stroke_m: float = 0.100
    velocity_mps: float = 1.5
    acceleration_mps2: float = 150.0

    def __post_init__(self) -> None:
        for key in ("stroke_m", "velocity_mps", "acceleration_mps2"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"post limit {key} must be a positive number, got {v!r}")
        lo, hi = dbc_setpoint_range_m()
        if self.stroke_m > min(-lo, hi):
            raise ConfigError(
                f"post limit stroke_m {self.stroke_m} m exceeds the DBC setpoint range "
                f"{lo * 1e3:.2f}..{hi * 1e3:.2f} mm")


@dataclass
class DriveProfile:
    """Post displacement setpoints sampled uniformly from t = 0.

    rate_hz: sample rate [Hz]; x: array (N, 4) of displacements [m], columns FL FR RL RR;
    metadata: JSON-able description (name, options, seed, limits...).
    """

    rate_hz: float
    x: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=float)
        if self.x.ndim != 2 or self.x.shape[1] != len(CORNERS):
            raise ProfileError(f"profile must have {len(CORNERS)} columns {' '.join(CORNERS)}, got shape {self.x.shape}")
        if self.x.shape[0] < 2:
            raise ProfileError("profile needs at least 2 samples")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ProfileError(f"profile rate must be positive, got {self.rate_hz} Hz")
        bad = ~np.isfinite(self.x)
        if bad.any():
            k, c = np.argwhere(bad)[0]
            raise ProfileError(f"profile holds {self.x[k, c]} on {CORNERS[c]} at t={k / self.rate_hz:.4f} s")

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.x.shape[0]

    @property
    def t(self) -> np.ndarray:
        """Time of each sample [s], k / rate."""
        return np.arange(self.n) / self.rate_hz

    @property
    def duration_s(self) -> float:
        """Time of the last sample [s]."""
        return (self.n - 1) / self.rate_hz

    def corner(self, name: str) -> np.ndarray:
        """Displacement column of corner FL/FR/RL/RR [m]."""
        return self.x[:, CORNERS.index(name)]

    def sample(self, k: int) -> np.ndarray:
        """Setpoints of sample k [m] (4,), zeros before 0 and past the end (the rig rests at 0)."""
        if 0 <= k < self.n:
            return self.x[k]
        return np.zeros(len(CORNERS))

    def resample(self, rate_hz: float) -> DriveProfile:
        """The profile at another rate over the same span (monotone cubic PCHIP, no overshoot)."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ProfileError(f"resample rate must be positive, got {rate_hz} Hz")
        if rate_hz == self.rate_hz:
            return DriveProfile(self.rate_hz, self.x.copy(), dict(self.metadata))
        from scipy.interpolate import PchipInterpolator

        n_new = int(math.floor(self.duration_s * rate_hz + 1e-9)) + 1
        t_new = np.arange(n_new) / rate_hz
        x_new = PchipInterpolator(self.t, self.x, axis=0)(t_new)
        meta = dict(self.metadata, rate_hz=rate_hz, resampled_from_hz=self.rate_hz)
        return DriveProfile(rate_hz, x_new, meta)

    def derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        """(velocity, acceleration) the setpoints ask for [m/s, m/s^2], by finite differences:
        v[k] = (x[k] - x[k-1]) rate (v[0] from rest), a[k] = (x[k+1] - 2 x[k] + x[k-1]) rate^2
        with x = 0 before the start and after the end (the post rests there)."""
        r = self.rate_hz
        padded = np.vstack([np.zeros((1, 4)), self.x, np.zeros((1, 4))])
        v = np.diff(padded, axis=0)[:-1] * r
        a = (padded[2:] - 2 * padded[1:-1] + padded[:-2]) * r * r
        return v, a

    def peaks(self) -> dict[str, dict[str, float]]:
        """Per corner: peak |displacement| [m], |velocity| [m/s], |acceleration| [m/s^2]."""
        v, a = self.derivatives()
        return {
            c: {"disp_m": float(np.abs(self.x[:, i]).max()), "vel_mps": float(np.abs(v[:, i]).max()),
                "acc_mps2": float(np.abs(a[:, i]).max())}
            for i, c in enumerate(CORNERS)
        }

    def check(self, limits: PostLimits | None = None) -> None:
        """Raise ProfileError if the profile breaks a post limit; see :func:`check_limits`."""
        check_limits(self, limits)

    def summary(self) -> str:
        """One line: peak disp [mm] / vel [m/s] / acc [m/s^2] per corner."""
        parts = [f"{c} {p['disp_m'] * 1e3:.1f} mm {p['vel_mps']:.3f} m/s {p['acc_mps2']:.1f} m/s^2"
                 for c, p in self.peaks().items()]
        return f"{self.metadata.get('name', 'profile')} {self.duration_s:.2f} s @ {self.rate_hz:g} Hz: " + "; ".join(parts)


def check_limits(profile: DriveProfile, limits: PostLimits | None = None) -> None:
    """Check a profile against the post limits (eq.-free: what the setpoints ask of a post).

    Order: stroke, velocity, acceleration (the first one broken is named, with the corner, the
    first time and the peak value; the other broken limits are listed after it). A value equal
    to a limit is allowed. Velocity and acceleration are the finite differences of
    :meth:`DriveProfile.derivatives`, i.e. what the sampled setpoints really ask for.
    """
    limits = limits or PostLimits()
    v, a = profile.derivatives()
    checks = (
        ("stroke", limits.stroke_m, profile.x, "m", 1e3, "mm"),
        ("velocity", limits.velocity_mps, v, "m/s", 1.0, "m/s"),
        ("acceleration", limits.acceleration_mps2, a, "m/s^2", 1.0, "m/s^2"),
    )
    broken = []
    for name, limit, arr, _, scale, unit in checks:
        over = np.abs(arr) > limit
        if over.any():
            k, c = np.argwhere(over)[0]  # argwhere is row-major: first time, then corner order
            peak = float(np.abs(arr).max())
            broken.append((name, limit * scale, unit, k / profile.rate_hz, CORNERS[c], peak * scale))
    if broken:
        name, lim, unit, t, corner, peak = broken[0]
        msg = (f"profile breaks the post {name} limit {lim:g} {unit} at t={t:.3f} s on {corner} "
               f"(peak {_fmt(peak)} {unit})")
        if len(broken) > 1:
            msg += "; also breaks " + ", ".join(f"{b[0]} ({_fmt(b[5])} > {b[1]:g} {b[2]})" for b in broken[1:])
        raise ProfileError(msg)


def _fmt(v: float) -> str:
    """3 significant figures without exponent clutter: 1.55, 15.0, 123.4, 7500."""
    return f"{v:.3g}" if v < 10 else (f"{v:.1f}" if v < 1000 else f"{v:.0f}")


# ---------------------------------------------------------------------------------------
# Building blocks
# ---------------------------------------------------------------------------------------

def ramp_window(n: int, rate_hz: float, ramp_s: float = DEFAULT_RAMP_S) -> np.ndarray:
    """Raised-cosine ramp in and out: w = (1 - cos(pi t / ramp))/2 over the first ramp_s, 1 in
    the middle, mirrored over the last ramp_s. w and dw/dt are 0 at both ends, so the post
    starts and ends at rest with continuous velocity."""
    if ramp_s < 0 or not math.isfinite(ramp_s):
        raise ProfileError(f"ramp must be >= 0 s, got {ramp_s}")
    t = np.arange(n) / rate_hz
    T = (n - 1) / rate_hz
    if ramp_s == 0:
        return np.ones(n)
    if 2 * ramp_s > T:
        raise ProfileError(f"duration {T:.3f} s is shorter than the two ramps of {ramp_s:g} s")
    w = np.ones(n)
    up = t < ramp_s
    w[up] = 0.5 * (1 - np.cos(np.pi * t[up] / ramp_s))
    down = t > T - ramp_s
    w[down] = 0.5 * (1 - np.cos(np.pi * (T - t[down]) / ramp_s))
    return w


def _ramp(ramp_s: float | None, duration: float | None) -> float:
    """The ramp length [s]: as given, or the default 1 s shortened to a quarter of a short duration."""
    if ramp_s is not None:
        return ramp_s
    if duration is None or not (isinstance(duration, (int, float)) and duration > 0):
        return DEFAULT_RAMP_S
    return min(DEFAULT_RAMP_S, duration / 4)


def _n_for(duration: float, rate: float) -> int:
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ProfileError(f"duration must be positive, got {duration!r} s")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ProfileError(f"rate must be positive, got {rate!r} Hz")
    return int(round(duration * rate)) + 1  # t = 0 .. duration inclusive


def _positive(name: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ProfileError(f"{name} must be a number, got {v!r}") from None
    if not (math.isfinite(f) and f > 0):
        raise ProfileError(f"{name} must be positive, got {v!r}")
    return f


def bump_profile(duration: float | None, rate: float, rng: np.random.Generator, *,
                 height_m: float = DEFAULT_BUMP["height_m"], length_m: float = DEFAULT_BUMP["length_m"],
                 speed_mps: float = DEFAULT_BUMP["speed_mps"], wheelbase_m: float = CHAPTER_WHEELBASE_M,
                 ramp_s: float | None = None, lead_s: float = 0.5, settle_s: float = 3.0,
                 name: str = "bump") -> DriveProfile:
    """Bump of eq. 4.44 under both axles: the front posts (FL = FR) see it at t_f = ramp + lead,
    the rear posts (RL = RR) a wheelbase later, t_f + wheelbase/speed. duration None gives
    t_f + wheelbase/speed + length/speed + settle + ramp."""
    ramp_s = _ramp(ramp_s, duration)
    length_m = _positive("bump length", length_m)
    speed_mps = _positive("speed", speed_mps)
    wheelbase_m = _positive("wheelbase", wheelbase_m)
    t_front = ramp_s + lead_s
    delay = wheelbase_m / speed_mps
    need = t_front + delay + length_m / speed_mps + ramp_s
    if duration is None:
        duration = need + settle_s
    elif duration < need:
        raise ProfileError(f"duration {duration:g} s is too short for the rear bump: need at least {need:.2f} s")
    n = _n_for(duration, rate)
    t = np.arange(n) / rate
    front = road.bump(t - t_front, height_m, length_m, speed_mps)
    rear = road.bump(t - t_front - delay, height_m, length_m, speed_mps)
    x = np.column_stack([front, front, rear, rear]) * ramp_window(n, rate, ramp_s)[:, None]
    meta = {"kind": "bump", "equation": "4.44", "height_m": height_m, "length_m": length_m,
            "speed_mps": speed_mps, "wheelbase_m": wheelbase_m, "t_front_s": t_front,
            "wheelbase_delay_s": delay, "analytic_peaks": road.bump_peaks(height_m, length_m, speed_mps)}
    return DriveProfile(rate, x, _meta(name, duration, rate, ramp_s, meta))


def chapter_bump_profile(duration: float | None, rate: float, rng: np.random.Generator, **options) -> DriveProfile:
    """The chapter's simulated bump (4.4.3.1: 0.06 m high, 0.1 m long, 30 km/h); refused by the limits."""
    opts = dict(CHAPTER_BUMP)
    opts.update(options)
    return bump_profile(duration, rate, rng, name="chapter-bump", **opts)


def random_profile(duration: float | None, rate: float, rng: np.random.Generator, *,
                   amplitude_m: float = 0.010, amplitude_kind: str = "peak", f_lo_hz: float = 0.1,
                   f_hi_hz: float = 20.0, shape: str = "displacement", ramp_s: float | None = None,
                   name: str = "random") -> DriveProfile:
    """Band-limited random drive (section 4.4.4: 10 mm, 0.1-20 Hz): four independent posts, each
    zero-phase band-limited by inverse FFT (brick wall, flat displacement PSD by default; shape
    'velocity' gives a road-like 1/f^2 displacement PSD), ramped, then scaled so that its
    peak |x| (amplitude_kind 'peak', default) or its RMS ('rms') equals amplitude_m exactly."""
    duration = 20.0 if duration is None else duration
    ramp_s = _ramp(ramp_s, duration)
    amplitude_m = _positive("amplitude", amplitude_m)
    if amplitude_kind not in ("peak", "rms"):
        raise ProfileError(f"amplitude kind must be 'peak' or 'rms', got {amplitude_kind!r}")
    if not (0 < f_lo_hz < f_hi_hz <= rate / 2):
        raise ProfileError(f"band must satisfy 0 < {f_lo_hz} < {f_hi_hz} <= rate/2 = {rate / 2:g} Hz")
    n = _n_for(duration, rate)
    w = ramp_window(n, rate, ramp_s)
    cols = []
    for _ in CORNERS:
        try:
            s = road.band_limited_noise(rate, n / rate, f_lo_hz, f_hi_hz, rng, shape)[:n]
        except ValueError as exc:
            raise ProfileError(str(exc)) from None
        s = s * w
        ref = np.abs(s).max() if amplitude_kind == "peak" else np.sqrt(np.mean(s**2))
        cols.append(s * amplitude_m / ref)
    meta = {"kind": "random", "amplitude_m": amplitude_m, "amplitude_kind": amplitude_kind,
            "band_hz": [f_lo_hz, f_hi_hz], "shape": shape, "posts": "independent"}
    return DriveProfile(rate, np.column_stack(cols), _meta(name, duration, rate, ramp_s, meta))


def iso_profile(duration: float | None, rate: float, rng: np.random.Generator, *, grade: str = "B",
                speed_mps: float = 20.0, wheelbase_m: float = CHAPTER_WHEELBASE_M, coherence: float = 0.0,
                n_band: tuple[float, float] = (road.N_MIN, road.N_MAX), f_band_hz: tuple[float, float] = (0.1, 20.0),
                ramp_s: float | None = None, name: str | None = None) -> DriveProfile:
    """ISO 8608 road of Table 4.1 at a speed (eq. 4.4, 4.9-4.10, inverse FFT): Gq(f) = Gq(n0) n0^2 u / f^2
    over f = u n_band intersected with the rig band f_band_hz (default 0.1-20 Hz). Left and
    right tracks are two realisations with correlation coefficient ``coherence`` (0 =
    independent, the default; 1 = identical), the same at every frequency. The rear posts play
    their track a wheelbase later (delay wheelbase/speed, exact fractional delay in the
    frequency domain), then all posts are ramped."""
    duration = 20.0 if duration is None else duration
    ramp_s = _ramp(ramp_s, duration)
    g = road.grade(grade) if not isinstance(grade, road.RoadGrade) else grade
    speed_mps = _positive("speed", speed_mps)
    wheelbase_m = _positive("wheelbase", wheelbase_m)
    if not 0.0 <= coherence <= 1.0:
        raise ProfileError(f"coherence must be in [0, 1], got {coherence}")
    lo = max(n_band[0] * speed_mps, f_band_hz[0])
    hi = min(n_band[1] * speed_mps, f_band_hz[1], rate / 2)
    if not lo < hi:
        raise ProfileError(f"no overlap between the road band {n_band[0] * speed_mps:.3g}-{n_band[1] * speed_mps:.3g} Hz "
                           f"and the rig band {f_band_hz[0]:g}-{f_band_hz[1]:g} Hz at {speed_mps:g} m/s")
    n = _n_for(duration, rate)
    delay = wheelbase_m / speed_mps
    span = n / rate + delay + 1.0  # periodic length: no wrap-around inside the profile
    psd = lambda f: road.gq_temporal(f, speed_mps, g.gq_n0_m3)  # noqa: E731
    try:
        # rows: x(t + delay) for the front, x(t) for the rear, so front(t) = rear(t + delay)
        left = road.inverse_fft_noise(psd, rate, span, rng, (lo, hi), delays_s=(-delay, 0.0))[:, :n]
        other = road.inverse_fft_noise(psd, rate, span, rng, (lo, hi), delays_s=(-delay, 0.0))[:, :n]
    except ValueError as exc:
        raise ProfileError(str(exc)) from None
    right = coherence * left + math.sqrt(1 - coherence**2) * other
    x = np.column_stack([left[0], right[0], left[1], right[1]]) * ramp_window(n, rate, ramp_s)[:, None]
    meta = {"kind": "iso", "grade": g.name, "gq_n0_m3": g.gq_n0_m3, "speed_mps": speed_mps,
            "wheelbase_m": wheelbase_m, "wheelbase_delay_s": delay, "coherence": coherence,
            "band_hz": [lo, hi], "sigma_band_m": road.sigma_band(g.gq_n0_m3, lo / speed_mps, hi / speed_mps),
            "generator": "inverse_fft", "equations": "4.4, 4.9, 4.10"}
    return DriveProfile(rate, x, _meta(name or f"iso-{g.name}", duration, rate, ramp_s, meta))


ROAD_RANDOM: dict[str, Any] = {"grade": "B", "speed_mps": 20.0, "f_band_hz": (0.1, 20.0)}
"""The road-like random drive ``random-road``: ISO 8608 grade B (Gq(n0) = 64e-6 m^3, Table 4.1)
at 72 km/h, displacement PSD Gq(f) = Gq(n0) n0^2 u / f^2 over the whole rig band 0.1-20 Hz."""


def road_random_profile(duration: float | None, rate: float, rng: np.random.Generator, *,
                        grade: str = ROAD_RANDOM["grade"], speed_mps: float = ROAD_RANDOM["speed_mps"],
                        f_band_hz: tuple[float, float] = ROAD_RANDOM["f_band_hz"], **options) -> DriveProfile:
    """The road-like reading of the chapter's "random 0.1-20 Hz" rig drive (4.4.4): the ISO 8608
    n^-2 displacement spectrum of a grade-B road at 72 km/h, band-limited (brick wall) to the
    rig band 0.1-20 Hz, i.e. the spatial band is f_band / speed (0.005-1 1/m at 20 m/s) instead
    of Table 4.1's 0.011-2.83 1/m. Left and right tracks independent, rear posts a wheelbase
    behind the front ones, played at the road's own amplitude (RMS 11.3 mm per post at the
    defaults, most of it below 1 Hz). Unlike the flat-displacement ``random`` drive it puts
    the body-mode band (about 1.2 Hz) 13 dB higher and the wheel-hop band (about 11 Hz) 6 dB
    lower, as a road does."""
    speed_mps = _positive("speed", speed_mps)
    lo, hi = f_band_hz
    return iso_profile(duration, rate, rng, grade=grade, speed_mps=speed_mps, f_band_hz=(lo, hi),
                       n_band=(lo / speed_mps, hi / speed_mps), name="random-road", **options)


def sweep_profile(duration: float | None, rate: float, rng: np.random.Generator, *,
                  amplitude_m: float = 0.010, f_start_hz: float = 0.5, f_end_hz: float = 20.0,
                  max_velocity_mps: float | None = 0.5, max_acceleration_mps2: float | None = 75.0,
                  ramp_s: float | None = None, name: str = "sweep") -> DriveProfile:
    """Logarithmic sine sweep on all four posts in phase (heave), f(t) = f0 (f1/f0)^(t'/T') over
    the span between the ramps. The displacement amplitude at frequency f is
    min(amplitude, max_velocity/(2 pi f), max_acceleration/(2 pi f)^2): constant displacement
    at low frequency, then constant velocity, then constant acceleration. Set a cap to None to
    drop it. The default caps (0.5 m/s, 75 m/s^2) sit well inside the default post limits."""
    duration = 30.0 if duration is None else duration
    ramp_s = _ramp(ramp_s, duration)
    amplitude_m = _positive("amplitude", amplitude_m)
    if not (0 < f_start_hz < f_end_hz <= rate / 2):
        raise ProfileError(f"sweep must satisfy 0 < {f_start_hz} < {f_end_hz} <= rate/2 = {rate / 2:g} Hz")
    n = _n_for(duration, rate)
    t = np.arange(n) / rate
    T = duration - 2 * ramp_s
    if T <= 0:
        raise ProfileError(f"duration {duration:g} s leaves no time between the ramps of {ramp_s:g} s")
    tau = np.clip(t - ramp_s, 0.0, T)
    k = math.log(f_end_hz / f_start_hz) / T
    f_inst = f_start_hz * np.exp(k * tau)
    # in the ramps the sine goes on at f_start before and at f_end after the sweep
    phase = (2 * np.pi * f_start_hz * (np.exp(k * tau) - 1) / k
             + 2 * np.pi * f_start_hz * np.minimum(t - ramp_s, 0.0)
             + 2 * np.pi * f_end_hz * np.maximum(t - ramp_s - T, 0.0))
    amp = np.full(n, amplitude_m)
    if max_velocity_mps is not None:
        amp = np.minimum(amp, _positive("max velocity", max_velocity_mps) / (2 * np.pi * f_inst))
    if max_acceleration_mps2 is not None:
        amp = np.minimum(amp, _positive("max acceleration", max_acceleration_mps2) / (2 * np.pi * f_inst) ** 2)
    s = amp * np.sin(phase) * ramp_window(n, rate, ramp_s)
    meta = {"kind": "sweep", "amplitude_m": amplitude_m, "f_start_hz": f_start_hz, "f_end_hz": f_end_hz,
            "max_velocity_mps": max_velocity_mps, "max_acceleration_mps2": max_acceleration_mps2,
            "law": "log", "posts": "in phase"}
    return DriveProfile(rate, np.column_stack([s] * 4), _meta(name, duration, rate, ramp_s, meta))


def _meta(name: str, duration: float, rate: float, ramp_s: float, extra: dict) -> dict:
    return {"name": name, "duration_s": float(duration), "rate_hz": float(rate), "ramp_s": ramp_s,
            "units": "m", **extra}


Builder = Callable[..., DriveProfile]
PROFILES: dict[str, Builder] = {
    "bump": bump_profile,
    "chapter-bump": chapter_bump_profile,
    "random": random_profile,
    "random-road": road_random_profile,
    "sweep": sweep_profile,
    **{f"iso-{g}": (lambda grade: (lambda d, r, rng, **o: iso_profile(d, r, rng, grade=grade, **o)))(g)
       for g in road.GRADES},
}
"""Profile builders by name: ``builder(duration_s | None, rate_hz, rng, **options)``."""


def profile_names() -> list[str]:
    """Names ``make_profile`` accepts besides a CSV path."""
    return list(PROFILES)


def make_profile(name_or_path: str | Path, duration: float | None = None, rate: float | None = DEFAULT_RATE_HZ,
                 seed: int | None = None, *, limits: PostLimits | None = None, check: bool = True,
                 **options: Any) -> DriveProfile:
    """Build (or load) a drive profile and check it against the post limits.

    name_or_path: a name of :data:`PROFILES` (``bump``, ``chapter-bump``, ``random``, ``iso-A`` ..
        ``iso-H``, ``sweep``) or the path of a CSV drive file (see :func:`load_csv`).
    duration: [s]; None = the profile's default (bump: long enough for the rear axle plus 3 s
        of settling; random/iso: 20 s; sweep: 30 s). For a file: None keeps its length, a
        shorter value cuts it (refused unless it still ends at rest), a longer one pads with 0.
    rate: sample rate [Hz] (default 500 = the loop rate); a file is resampled to it; None
        keeps the file's rate.
    seed: seed of the numpy Generator for the random profiles (None = fresh entropy).
    options: builder keywords in SI, e.g. ``amplitude_m``, ``speed_mps``, ``wheelbase_m``,
        ``height_m``, ``length_m``, ``coherence``, ``ramp_s``, ``f_start_hz``.
    Raises ProfileError (a RigError) with a one-line message for anything wrong.
    """
    _check_size(duration, rate)
    key = str(name_or_path)
    if key in PROFILES:
        builder = PROFILES[key]
        try:
            prof = builder(duration, DEFAULT_RATE_HZ if rate is None else rate, np.random.default_rng(seed), **options)
        except TypeError as exc:
            raise ProfileError(f"profile {key}: {exc}") from None
        prof.metadata["seed"] = seed
    elif key.lower().endswith(".csv") or _is_rpc3(key) or Path(key).exists():
        if options:
            raise ProfileError(f"options {sorted(options)} do not apply to a drive file")
        prof = load_drive_file(key)
        _check_size(prof.duration_s, rate)  # before a resample allocates
        if duration is None:
            _check_at_rest(prof, key)  # on the file's own samples, before a resample allocates
        if rate is not None and rate != prof.rate_hz:
            prof = prof.resample(rate)
        if duration is not None:
            prof = _fit_duration(prof, duration)
        _check_at_rest(prof, key)
    else:
        raise ProfileError(f"unknown profile {key!r}; expected one of {', '.join(PROFILES)} or a .csv file")
    if check:
        check_limits(prof, limits)
        prof.metadata["limits"] = asdict(limits or PostLimits())
    return prof


def _is_rpc3(path: str) -> bool:
    from rig.profiles.rpc3 import is_rpc3_path

    return is_rpc3_path(path)


def load_drive_file(path: str | Path) -> DriveProfile:
    """A drive file: RPC III (.rsp .drv .tim .rpc, see rig.profiles.rpc3) or CSV (:func:`load_csv`)."""
    if _is_rpc3(str(path)):
        from rig.profiles.rpc3 import load_drive_rsp

        return load_drive_rsp(path)
    return load_csv(path)


def save_drive_file(profile: DriveProfile, path: str | Path) -> Path:
    """Write a drive as RPC III when the name ends .rsp/.drv/.tim/.rpc, else as CSV."""
    if _is_rpc3(str(path)):
        from rig.profiles.rpc3 import save_drive_rsp

        return save_drive_rsp(profile, path)
    return save_csv(profile, path)


def _check_size(duration: float | None, rate: float | None) -> None:
    """Duration and rate within rig.inputs' bounds, before any array is built."""
    from rig.errors import ConfigError
    from rig.inputs import MAX_DURATION_S, MAX_PROFILE_SAMPLES, MAX_RATE_HZ, MIN_RATE_HZ, check_number

    try:
        if rate is not None:
            check_number("rate", rate, MIN_RATE_HZ, MAX_RATE_HZ, "Hz")
        if duration is not None:
            check_number("duration", duration, 0.0, MAX_DURATION_S, "s", lo_open=True)
            if duration * (rate or DEFAULT_RATE_HZ) + 1 > MAX_PROFILE_SAMPLES:
                raise ConfigError(f"duration {duration:g} s at {rate or DEFAULT_RATE_HZ:g} Hz is more than "
                                  f"{MAX_PROFILE_SAMPLES} samples")
    except ConfigError as exc:
        raise ProfileError(str(exc)) from None


def _fit_duration(prof: DriveProfile, duration: float) -> DriveProfile:
    n = _n_for(duration, prof.rate_hz)
    if n <= prof.n:
        x = prof.x[:n]
    else:
        x = np.vstack([prof.x, np.zeros((n - prof.n, 4))])
    return DriveProfile(prof.rate_hz, x, dict(prof.metadata, duration_s=float(duration)))


AT_REST_M = 0.05e-3
"""A drive file must start and end within this of 0 [m] (the DBC setpoint resolution)."""


def _check_at_rest(prof: DriveProfile, where: str) -> None:
    for label, k in (("start", 0), ("end", prof.n - 1)):
        worst = int(np.argmax(np.abs(prof.x[k])))
        if abs(prof.x[k, worst]) > AT_REST_M:
            raise ProfileError(
                f"{where}: profile does not {label} at rest ({CORNERS[worst]} = {prof.x[k, worst] * 1e3:.2f} mm "
                f"at t={k / prof.rate_hz:.3f} s); give it a ramp (rig profile writes ramped files)")


# ---------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------

DRIVE_SEED = 1
"""The one default seed of the random drives, in every command that builds one (`rig run`,
`rig profile`, `rig experiment`): the profile previewed is the one played."""

CSV_MAGIC = "# rig drive profile v1"
_UNIT_SCALE = {"m": 1.0, "mm": 1e-3}


def save_csv(profile: DriveProfile, path: str | Path) -> Path:
    """Write ``path``: a magic comment line, ``# metadata: {json}``, the header
    ``t_s,FL_m,FR_m,RL_m,RR_m``, then one row per sample (repr floats: the round trip is exact)."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps(profile.metadata, default=_jsonable, sort_keys=True)
    with path.open("w", newline="") as fh:
        fh.write(f"{CSV_MAGIC}\n# metadata: {meta}\n")
        fh.write("t_s," + ",".join(f"{c}_m" for c in CORNERS) + "\n")
        t = profile.t
        for k in range(profile.n):
            fh.write(f"{float(t[k])!r}," + ",".join(repr(float(v)) for v in profile.x[k]) + "\n")
    return path


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def load_csv(path: str | Path) -> DriveProfile:
    """Read a drive CSV. Lines starting with '#' are comments (``# metadata: {json}`` is kept).
    The header must be ``t_s`` then the four corners, each ``<corner>_m`` or ``<corner>_mm``
    (FL FR RL RR, any order). Time must start at 0 (within one sample), increase uniformly
    (within 1e-6 of a sample period plus 1e-9 s), and every value must be a finite number.
    Any fault raises ProfileError naming the file and the line."""
    from array import array

    from rig.inputs import MAX_CSV_BYTES, MAX_PROFILE_SAMPLES, iter_text_lines

    path = Path(path)
    meta: dict[str, Any] = {}
    header: list[str] | None = None
    # rows as flat doubles (8 bytes a value), read line by line: a large file costs about
    # its values, not a copy of its text plus a Python list per row
    flat = array("d")
    lines = array("q")
    n_rows = 0
    for lineno, line in _lines_of(iter_text_lines(path, "drive file", MAX_CSV_BYTES)):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if stripped.startswith("# metadata:"):
                try:
                    meta = json.loads(stripped[len("# metadata:"):])
                except json.JSONDecodeError:
                    raise ProfileError(f"{path} line {lineno}: metadata is not valid JSON") from None
            continue
        cells = next(csv.reader([stripped]))
        if header is None:
            header = [c.strip() for c in cells]
            cols, scales = _parse_header(header, path, lineno)
            continue
        if len(cells) != len(header):
            raise ProfileError(f"{path} line {lineno}: expected {len(header)} values, got {len(cells)}")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise ProfileError(f"{path} line {lineno}: not a number in {stripped[:60]!r}") from None
        bad = [header[i] for i, v in enumerate(vals) if not math.isfinite(v)]
        if bad:
            raise ProfileError(f"{path} line {lineno}: {bad[0]} is {vals[header.index(bad[0])]} (NaN/inf not allowed)")
        if n_rows >= MAX_PROFILE_SAMPLES:
            raise ProfileError(f"{path}: more than {MAX_PROFILE_SAMPLES} samples (rig.inputs.MAX_PROFILE_SAMPLES)")
        flat.extend(vals)
        lines.append(lineno)
        n_rows += 1
    if header is None:
        raise ProfileError(f"{path}: no header line (expected t_s,FL_m,FR_m,RL_m,RR_m)")
    if n_rows < 2:
        raise ProfileError(f"{path}: needs at least 2 samples, has {n_rows}")
    data = np.frombuffer(flat, dtype=float).reshape(n_rows, len(header))
    t = data[:, cols[0]]
    dt = np.diff(t)
    if dt[0] <= 0:
        raise ProfileError(f"{path} line {lines[1]}: time does not increase ({float(t[1])!r} after {float(t[0])!r})")
    period = (t[-1] - t[0]) / (len(t) - 1)
    tol = 1e-6 * period + 1e-9
    dt -= period
    np.abs(dt, out=dt)
    off = dt > tol  # (dt now holds |dt - period|: the sign is read from t below)
    if off.any():
        k = int(np.argmax(off))
        what = "does not increase" if t[k + 1] <= t[k] else "is not uniform"
        raise ProfileError(f"{path} line {lines[k + 1]}: time {what} ({float(t[k + 1])!r} after {float(t[k])!r}, "
                           f"sample period {float(period)!r} s)")
    if abs(t[0]) > tol:
        raise ProfileError(f"{path} line {lines[0]}: time must start at 0, starts at {float(t[0])!r} s")
    rate = 1.0 / float(period)
    duration = float(t[-1] - t[0])
    from rig.inputs import MAX_DURATION_S, MAX_RATE_HZ, MIN_RATE_HZ

    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise ProfileError(f"{path}: sample period {float(period):g} s ({rate:g} Hz) is outside "
                           f"{MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz")
    if duration > MAX_DURATION_S:
        raise ProfileError(f"{path}: {duration:g} s long, over the {MAX_DURATION_S:g} s limit")
    x = np.empty((n_rows, len(CORNERS)))
    for i in range(len(CORNERS)):  # in place: no temporary column per corner
        np.multiply(data[:, cols[1 + i]], scales[i], out=x[:, i])
    del data, t, dt, off, flat
    meta = dict(meta, source=str(path), rate_hz=1.0 / period)
    return DriveProfile(1.0 / period, x, meta)


def _lines_of(numbered):
    """(line number, line) without the line ends (as str.splitlines gives them); a file
    fault (rig.inputs: not a regular file, too big, binary) as a ProfileError."""
    from rig.errors import ConfigError

    try:
        for lineno, line in numbered:
            yield lineno, line.rstrip("\r\n")
    except ConfigError as exc:
        raise ProfileError(str(exc)) from None


def _parse_header(header: list[str], path: Path, lineno: int) -> tuple[list[int], list[float]]:
    expected = "t_s," + ",".join(f"{c}_m" for c in CORNERS)
    if len(header) != 1 + len(CORNERS) or header.count("t_s") != 1:
        raise ProfileError(f"{path} line {lineno}: header must be {expected} (got {','.join(header)})")
    cols = [header.index("t_s")]
    scales = []
    for c in CORNERS:
        found = [(i, h) for i, h in enumerate(header) if h.rsplit("_", 1)[0] == c]
        if len(found) != 1 or found[0][1].rsplit("_", 1)[-1] not in _UNIT_SCALE:
            raise ProfileError(f"{path} line {lineno}: header must be {expected} (corner {c}: column "
                               f"{c}_m or {c}_mm, got {','.join(header)})")
        cols.append(found[0][0])
        scales.append(_UNIT_SCALE[found[0][1].rsplit("_", 1)[-1]])
    return cols, scales
