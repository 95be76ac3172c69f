"""The small protocol every plant model fills (see rig.plant.models)."""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

from rig import CORNERS

CAR_FRAMES: tuple[tuple[str, str, str], ...] = (
    # (message, signal prefix, noise kind), in the contract's order; the last completes a sample
    ("DAQ_POST", "POST_DISP", "disp"),
    ("DAQ_DEFLECTION", "DEFLECTION", "disp"),
    ("DAQ_ACCEL_WHEEL", "WHEEL_ACCEL", "accel"),
    ("DAQ_TYRE_LOAD", "TYRE_LOAD", "load"),
    ("DAQ_ACCEL_BODY", "BODY_ACCEL", "accel"),
)


def car_sample_frames() -> tuple[tuple[str, tuple[str, ...]], ...]:
    return tuple((msg, tuple(f"{prefix}_{c}" for c in CORNERS)) for msg, prefix, _ in CAR_FRAMES)


def car_noise_kinds() -> tuple[str, ...]:
    return tuple(kind for _, _, kind in CAR_FRAMES for _ in CORNERS)


class PlantModel(ABC):
    """Physics of one plant. Values are SI; corner lists run over `corners` (indices into
    rig.CORNERS) only."""

    name: str = ""
    corners: tuple[int, ...] = ()
    sample_frames: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """(message, signal names) of one sample, in send order; the last completes the sample."""
    noise_kinds: tuple[str, ...] = ()
    """Noise kind of each signal of `sample_frames`, flattened (accel, disp, load, force, vel)."""

    @abstractmethod
    def step(self, setpoints: Sequence[float], fmr_start: Sequence[float], fmr_end: Sequence[float]) -> None:
        """Advance one sample: post setpoints [m] and Coulomb force magnitudes F_MR [N] at the
        start and end of the sample, per active corner."""

    @abstractmethod
    def measure(self, currents: Sequence[float]) -> list[float]:
        """True values of every signal of `sample_frames` at the current time (flattened),
        as a new list (the plant adds the sensor noise to it in place); `currents` are the
        coil currents [A] now, per active corner."""

    def measure_live(self, currents: Sequence[float], live: Sequence[int]) -> list[float]:
        """`measure` of the signals at indices `live` only (a new list; models override it
        where they can skip the others)."""
        vals = self.measure(currents)
        return [vals[k] for k in live]

    @abstractmethod
    def post_state(self) -> tuple[list[float], list[float]]:
        """Post (or bench rod) displacement [m] and velocity [m/s] per active corner."""

    def reset(self) -> None:  # noqa: B027  (not abstract: a model without state keeps this no-op)
        """Back to static equilibrium at rest."""
