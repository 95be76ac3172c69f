"""Assemble one coherent DAQ sample from the 5 DAQ frames that share a sample counter.

The plant sends, per sample, DAQ_POST, DAQ_DEFLECTION, DAQ_ACCEL_WHEEL, DAQ_TYRE_LOAD and
DAQ_ACCEL_BODY (last: the sample is complete), all with COUNTER = sample counter mod 16
(docs/contract.md). The assembler takes decoded frames (rig.wire.codec.Frame: ``name``,
``values`` in SI, ``counter``) and returns a :class:`Sample` when one is complete. A sample
that lost a frame (dropped by the codec) is completed when the next sample starts or when
the loop calls :meth:`SampleAssembler.flush` (its wait for the body frame timed out); the
missing signals keep their last values and the sample is marked incomplete.

No clock is read here: times come from the caller.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rig import CORNERS
from rig.wire.protection import COUNTER_MODULO, counter_delta

if TYPE_CHECKING:
    from rig.wire.codec import Frame

DAQ_FRAMES = ("DAQ_POST", "DAQ_DEFLECTION", "DAQ_ACCEL_WHEEL", "DAQ_TYRE_LOAD", "DAQ_ACCEL_BODY")
LAST_FRAME = "DAQ_ACCEL_BODY"

# measurement name per corner -> DBC signal prefix (values in SI from the codec)
SIGNALS = {
    "post_disp": "POST_DISP",      # x0 [m]
    "deflection": "DEFLECTION",    # x2 - x1 [m]
    "wheel_accel": "WHEEL_ACCEL",  # x1'' [m/s^2]
    "tyre_load": "TYRE_LOAD",      # dynamic tyre load [N]
    "body_accel": "BODY_ACCEL",    # x2'' [m/s^2]
}


@dataclass
class Sample:
    """One DAQ sample. ``index`` is the loop's unwrapped sample count (first sample 0),
    ``counter`` the 4-bit COUNTER, ``t`` the loop time [s] at which it was complete,
    ``values`` the merged SI signals, ``missing`` the DAQ frames not received for it,
    ``skipped`` the number of samples lost between the previous one and this one."""

    index: int
    counter: int
    t: float
    values: dict[str, float]
    missing: tuple[str, ...] = ()
    skipped: int = 0

    @property
    def complete(self) -> bool:
        return not self.missing

    def corner(self, corner: str) -> dict[str, float]:
        """Measurements of one corner: post_disp, deflection [m], wheel_accel, body_accel
        [m/s^2], tyre_load [N]."""
        v = self.values
        return {name: v.get(f"{prefix}_{corner}", 0.0) for name, prefix in SIGNALS.items()}


@dataclass
class SampleAssembler:
    """Collects DAQ frames into samples. Counts ``incomplete`` and ``skipped`` samples, and
    ``late`` frames (of a sample already closed by :meth:`flush`; ignored)."""

    values: dict[str, float] = field(default_factory=dict)
    incomplete: int = 0
    skipped: int = 0
    late: int = 0
    _counter: int | None = None
    _seen: set[str] = field(default_factory=set)
    _last_counter: int | None = None
    _index: int = -1

    def __post_init__(self) -> None:
        for prefix in SIGNALS.values():
            for corner in CORNERS:
                self.values.setdefault(f"{prefix}_{corner}", 0.0)

    @property
    def pending(self) -> bool:
        """True while a sample has some but not all of its frames."""
        return self._counter is not None

    def add(self, frame: Frame, t: float) -> Sample | None:
        """Feed one decoded frame at loop time t [s]. Returns a Sample when one completes:
        the body frame closes the current sample; a DAQ frame of a new counter closes the
        previous (incomplete) one first and returns it."""
        if frame.name not in DAQ_FRAMES:
            return None
        if self._counter is None and frame.counter == self._last_counter:
            self.late += 1  # a frame of the sample already closed incomplete: too late
            return None
        out = None
        if self._counter is not None and frame.counter != self._counter:
            out = self._close(t)
        if self._counter is None:
            self._counter = frame.counter
        self._seen.add(frame.name)
        self.values.update(frame.values)
        if frame.name == LAST_FRAME:
            # if an earlier partial sample was closed above, this newer one supersedes it
            return self._close(t)
        return out

    def flush(self, t: float) -> Sample | None:
        """Close a partial sample (the loop's wait for its body frame timed out)."""
        if self._counter is None:
            return None
        return self._close(t)

    def _close(self, t: float) -> Sample:
        counter = self._counter
        assert counter is not None  # called with a sample open
        missing = tuple(name for name in DAQ_FRAMES if name not in self._seen)
        if self._last_counter is None:
            gap = 1
        else:
            gap = counter_delta(self._last_counter, counter) or COUNTER_MODULO
        self._index += gap
        skipped = gap - 1
        self.skipped += skipped
        if missing:
            self.incomplete += 1
        self._last_counter = counter
        self._counter = None
        self._seen = set()
        return Sample(self._index, counter, t, dict(self.values), missing, skipped)
