"""Test schedules for the single-damper bench (section 4.4.2.1): rod motion and coil current
per sample, and where each current step sits. Pure functions of time; the bench session plays
them sample by sample.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.errors import ConfigError


@dataclass(frozen=True)
class StepEvent:
    """One commanded current step: sample index of the command and the hold around it."""

    sample: int
    current_from: float
    current_to: float
    hold_samples: int


@dataclass
class BenchSchedule:
    """Per-sample rod setpoint [m] and coil current command [A] at rate [Hz]."""

    rate: float
    rod_setpoint: np.ndarray
    current: np.ndarray
    steps: list[StepEvent] = field(default_factory=list)
    # For force-velocity tests: (first sample, last sample, current) of each settled window.
    windows: list[tuple[int, int, float]] = field(default_factory=list)

    @property
    def samples(self) -> int:
        return int(self.rod_setpoint.size)

    @property
    def duration(self) -> float:
        return self.samples / self.rate


def _triangle(t: np.ndarray, amplitude: float, velocity: float) -> np.ndarray:
    """Triangle starting at 0 going up: 0 -> +A -> -A -> 0 per period 4A/v."""
    period = 4.0 * amplitude / velocity
    phase = np.mod(t, period) / period  # 0..1
    return amplitude * np.where(
        phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4)
    )


def lag_test_schedule(
    rate: float = 500.0,
    velocity: float = 0.004,
    amplitude: float = 0.025,
    currents: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0),
    repeats: int = 3,
    hold: float = 0.4,
    wave: str = "triangle",
) -> BenchSchedule:
    """Constant-velocity rod motion with current steps 0 -> I -> 0 for each I in currents.

    triangle: rod velocity +-velocity [m/s] over +-amplitude [m]; period 4A/v (25 s by
    default). sine: 0.04 Hz at amplitude (the chapter's alternative), steps around the
    velocity peaks where the speed is near constant. Each stroke carries one full set of
    transitions (0-0.5, 0.5-0, 0-1.0, ...), centred in the stroke, each held for hold [s].
    repeats full periods are played.
    """
    if rate <= 0 or velocity <= 0 or amplitude <= 0 or hold <= 0:
        raise ConfigError("bench schedule: rate, velocity, amplitude and hold must be > 0")
    if repeats < 1:
        raise ConfigError("bench schedule: repeats must be >= 1")
    if not currents or any(not 0 < c <= 4.095 for c in currents):
        raise ConfigError("bench schedule: currents must be in (0, 4.095] A")
    if wave == "triangle":
        period = 4.0 * amplitude / velocity
        stroke = period / 2.0
        # full strokes run P/4..3P/4, 3P/4..5P/4, ...: their mid-points (rod at 0) are k P/2
        stroke_centres = [period * (0.5 + 0.5 * k) for k in range(2 * repeats)]
        total = period * (repeats + 0.5)
        t = np.arange(int(round(total * rate))) / rate
        rod = _triangle(t, amplitude, velocity)
    elif wave == "sine":
        freq = 0.04
        period = 1.0 / freq
        stroke = period / 2.0
        # speed peaks (rod at 0) at k P/2
        stroke_centres = [period * 0.5 * (k + 1) for k in range(2 * repeats)]
        total = period * (repeats + 0.5)
        t = np.arange(int(round(total * rate))) / rate
        rod = amplitude * np.sin(2 * np.pi * freq * t)
    else:
        raise ConfigError(f"bench schedule: wave must be 'triangle' or 'sine', got {wave!r}")
    levels: list[float] = []
    for c in currents:
        levels += [c, 0.0]
    block = hold * len(levels)
    if block > 0.8 * stroke:
        raise ConfigError(
            f"bench schedule: {len(levels)} holds of {hold} s do not fit in a {stroke:.1f} s stroke"
        )
    current = np.zeros(t.size)
    steps: list[StepEvent] = []
    hold_n = int(round(hold * rate))
    for centre in stroke_centres:
        start = int(round((centre - block / 2.0) * rate))
        previous = 0.0
        for j, level in enumerate(levels):
            k = start + j * hold_n
            current[k : k + hold_n] = level
            steps.append(StepEvent(k, previous, level, hold_n))
            previous = level
    return BenchSchedule(rate=rate, rod_setpoint=rod, current=current, steps=steps)


def force_velocity_schedule(
    rate: float = 500.0,
    currents: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0),
    frequency: float = 1.5,
    amplitude: float = 0.02,
    cycles: int = 3,
    settle: float = 0.3,
) -> BenchSchedule:
    """Sine rod motion at frequency [Hz] and amplitude [m]; the current is held at each level
    for settle [s] + cycles periods; the settled windows are recorded for the fit."""
    if rate <= 0 or frequency <= 0 or amplitude <= 0 or cycles < 1 or settle < 0:
        raise ConfigError("force-velocity schedule: rate, frequency, amplitude > 0, cycles >= 1, settle >= 0")
    if len(set(currents)) < 3:
        raise ConfigError("force-velocity schedule: need at least 3 different currents to fit a1, a2, a3")
    per_level = settle + cycles / frequency
    lead_in = 1.0 / frequency  # one cycle at the first current before anything counts
    total = lead_in + per_level * len(currents)
    t = np.arange(int(round(total * rate))) / rate
    rod = amplitude * np.sin(2 * np.pi * frequency * t)
    current = np.full(t.size, float(currents[0]))
    windows = []
    for j, level in enumerate(currents):
        k0 = int(round((lead_in + j * per_level) * rate))
        k1 = int(round((lead_in + (j + 1) * per_level) * rate))
        current[k0:k1] = level
        windows.append((k0 + int(round(settle * rate)), k1, float(level)))
    return BenchSchedule(rate=rate, rod_setpoint=rod, current=current, windows=windows)


def lag_repeat_schedule(
    currents: tuple[float, ...],
    rate: float = 500.0,
    velocity: float = 0.004,
    hold: float = 0.4,
    amplitude: float | None = None,
) -> BenchSchedule:
    """A short lag test that plays the pairs 0 -> I -> 0 of `currents` again (damaged steps
    of a test, repeated): the same rod speed and hold, a triangle just long enough for the
    pairs plus 0.3 s of constant speed on each side (at most `amplitude`), two strokes."""
    if not currents:
        raise ConfigError("bench schedule: nothing to repeat")
    block = hold * 2 * len(currents)
    stroke = block / 0.8 + 0.6
    amp = velocity * stroke / 2.0
    if amplitude is not None:
        amp = min(max(amp, 0.0), amplitude)
    return lag_test_schedule(rate=rate, velocity=velocity, amplitude=amp, currents=tuple(currents), repeats=1,
                             hold=hold, wave="triangle")
