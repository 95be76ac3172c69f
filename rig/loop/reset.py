"""The explicit reset of latched nodes (`rig reset`, docs/safety.md).

An ESTOP heartbeat (from any sender) or a shaker interlock latches the shaker (SHAKER_STATUS
STATE INTERLOCK) and the driver (DRV_LATCH LATCHED, fail-safe current). Only a RIG_RESET
that repeats the challenge each latched node publishes clears it; no heartbeat mode and no
new run does. This module is the person's side of that exchange:

1. send a RIG_RESET with both challenges 0 (never a valid answer: challenges are nonzero):
   a query, which the nodes answer with their status frames in their next sample;
2. read SHAKER_STATUS and DRV_LATCH (their challenges) within ``timeout``;
3. if anything is latched, send RIG_RESET with the challenges read;
4. read the status again until the latches are seen cleared (or ``timeout``).

Each RIG_RESET goes out twice with consecutive counters: a receiver that last saw another
sender's reset counter drops the first as a counter fault and resynchronises on it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import can

from rig.errors import BusError, RigError
from rig.wire.codec import Codec

STATE_NAMES = ("OFF", "READY", "RUNNING", "INTERLOCK", "HOLD")
SHAKER_CAUSES = ("NONE", "SETPOINT_STROKE", "FEEDBACK_LIMIT", "ESTOP", "DRIVE_TIMEOUT")
DRV_CAUSES = ("NONE", "ESTOP", "FAULT")
INTERLOCK = 3


@dataclass
class LatchStatus:
    """What the nodes last said: shaker state/cause/challenge (None: not heard), driver
    latched/cause/challenge (None: not heard)."""

    shaker: tuple[int, int, int] | None = None
    driver: tuple[int, int, int] | None = None

    @property
    def shaker_latched(self) -> bool:
        return self.shaker is not None and self.shaker[0] == INTERLOCK

    @property
    def driver_latched(self) -> bool:
        return self.driver is not None and bool(self.driver[0])

    @property
    def latched(self) -> bool:
        return self.shaker_latched or self.driver_latched

    def describe(self) -> str:
        parts = []
        if self.shaker is None:
            parts.append("shaker not heard")
        else:
            state, cause, _ = self.shaker
            name = STATE_NAMES[state] if state < len(STATE_NAMES) else str(state)
            parts.append(f"shaker {name}" + (f" (cause {_name(SHAKER_CAUSES, cause)})" if state == INTERLOCK else ""))
        if self.driver is None:
            parts.append("driver not heard")
        else:
            latched, cause, _ = self.driver
            parts.append(f"driver latched (cause {_name(DRV_CAUSES, cause)})" if latched else "driver not latched")
        return ", ".join(parts)

    def as_dict(self) -> dict:
        return {
            "shaker": None if self.shaker is None else {
                "state": _name(STATE_NAMES, self.shaker[0]), "cause": _name(SHAKER_CAUSES, self.shaker[1]),
                "latched": self.shaker_latched},
            "driver": None if self.driver is None else {
                "latched": self.driver_latched, "cause": _name(DRV_CAUSES, self.driver[1])},
        }


def _name(names: tuple[str, ...], value: int) -> str:
    return names[value] if 0 <= value < len(names) else str(value)


@dataclass
class ResetResult:
    before: LatchStatus
    after: LatchStatus
    sent: int = 0
    events: list[str] = field(default_factory=list)

    @property
    def cleared(self) -> bool:
        return self.before.latched and not self.after.latched

    @property
    def ok(self) -> bool:
        return not self.after.latched

    def as_dict(self) -> dict:
        return {"ok": self.ok, "was_latched": self.before.latched, "cleared": self.cleared,
                "before": self.before.as_dict(), "after": self.after.as_dict(), "frames_sent": self.sent}


class Resetter:
    """The reset exchange on ``bus`` (module doc)."""

    def __init__(self, bus: can.BusABC, codec: Codec | None = None, timeout: float = 2.0):
        self.bus = bus
        self.codec = codec or Codec()
        self.timeout = timeout
        self.sent = 0
        self._ids = {self.codec.frame_id("SHAKER_STATUS"): "SHAKER_STATUS",
                     self.codec.frame_id("DRV_LATCH"): "DRV_LATCH"}

    def send_reset(self, shaker_challenge: int, drv_challenge: int) -> None:
        values = {"SHAKER_CHALLENGE": int(shaker_challenge), "DRV_CHALLENGE": int(drv_challenge)}
        for _ in range(2):
            try:
                self.bus.send(self.codec.encode("RIG_RESET", values))
            except (can.CanError, OSError, ValueError) as exc:
                raise BusError(f"cannot send RIG_RESET: {' '.join(str(exc).split())}") from None
            self.sent += 1

    def read_status(self, until=None) -> LatchStatus:
        """Status frames for up to ``timeout`` s: returns once both nodes were heard (and
        ``until(status)`` holds, when given)."""
        status = LatchStatus()
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return status
            msg = self.bus.recv(min(left, 0.05))
            if msg is None or msg.arbitration_id not in self._ids or msg.is_extended_id:
                continue
            # counters of a node we join mid-stream: any CRC-valid frame is current
            self.codec.reset_rx(self._ids[msg.arbitration_id])
            frame = self.codec.decode(msg)
            if frame is None:
                continue
            v = frame.values
            if frame.name == "SHAKER_STATUS":
                status.shaker = (int(v["STATE"]), int(v["CAUSE"]), int(v["CHALLENGE"]))
            else:
                status.driver = (int(v["LATCHED"]), int(v["CAUSE"]), int(v["CHALLENGE"]))
            if status.shaker is not None and status.driver is not None and (until is None or until(status)):
                return status

    def run(self) -> ResetResult:
        self.send_reset(0, 0)  # a query: 0 is never a challenge
        before = self.read_status()
        if before.shaker is None and before.driver is None:
            raise RigError(f"no SHAKER_STATUS or DRV_LATCH within {self.timeout:g} s: is a plant on the bus?")
        if not before.latched:
            return ResetResult(before, before, self.sent)
        shaker_c = before.shaker[2] if before.shaker is not None and before.shaker_latched else 0
        drv_c = before.driver[2] if before.driver is not None and before.driver_latched else 0
        self.send_reset(shaker_c, drv_c)
        after = self.read_status(until=lambda s: not s.latched)
        return ResetResult(before, after, self.sent)
