"""Fault injection on the receive side of the loop's bus, for tests and demonstrations
(`rig run --inject SPEC`). Specs:

- ``corrupt:N``  flip one payload bit of every N-th received frame (N >= 1, an integer), or
  ``corrupt:P`` with 0 < P < 1: of each frame with probability P (seeded, reproducible);
- ``dropout:K:N`` swallow every DAQ frame of samples K .. K+N-1 (counted in DAQ_ACCEL_BODY
  frames seen by the wrapper, so the window is in samples, not wall time);
- ``silence:K`` swallow every frame after the K-th DAQ sample (a plant that went quiet);
- ``txfail:K`` every send fails (python-can ``CanOperationError``) from the K-th DAQ sample on
  (a bus that went off or a full TX queue).

K and N are whole numbers of samples, K >= 0 and N >= 1.

The wrapper is not a python-can bus; it forwards send/shutdown to the real one.
"""
from __future__ import annotations

import math
import random
import time

import can

from rig.errors import RigError

DAQ_IDS = frozenset(range(512, 517))
BODY_ID = 512


def parse_inject(spec: str) -> tuple[str, tuple[float, ...]]:
    kind, _, rest = spec.partition(":")
    try:
        args = tuple(float(a) for a in rest.split(":")) if rest else ()
    except ValueError:
        raise RigError(f"bad --inject {spec!r}: numbers expected after the kind") from None
    need = {"corrupt": 1, "dropout": 2, "silence": 1, "txfail": 1}
    if kind not in need:
        raise RigError(f"bad --inject {spec!r}: kind must be one of {', '.join(need)}")
    if len(args) != need[kind]:
        raise RigError(f"bad --inject {spec!r}: {kind} takes {need[kind]} number(s)")
    if not all(math.isfinite(a) for a in args):
        raise RigError(f"bad --inject {spec!r}: numbers must be finite")
    if kind == "corrupt":
        n = args[0]
        if not (0 < n < 1 or (n >= 1 and n == int(n))):
            raise RigError(f"bad --inject {spec!r}: corrupt needs a whole N >= 1 or 0 < P < 1")
    else:
        if args[0] < 0 or args[0] != int(args[0]):
            raise RigError(f"bad --inject {spec!r}: K must be a whole number of samples >= 0, got {args[0]:g}")
        if kind == "dropout" and (args[1] < 1 or args[1] != int(args[1])):
            raise RigError(f"bad --inject {spec!r}: N must be a whole number of samples >= 1, got {args[1]:g}")
    return kind, args


class FaultyBus:
    """Wraps a bus; applies the receive faults of ``specs``. ``injected`` counts what it did."""

    def __init__(self, bus: can.BusABC, specs, rate: float = 500.0, seed: int = 0):
        self.bus = bus
        self.faults = [parse_inject(s) for s in specs]
        self.rng = random.Random(seed)
        self.frames = 0
        self.samples = 0
        self.injected = {"corrupted": 0, "swallowed": 0}
        self.channel_info = getattr(bus, "channel_info", "")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        for kind, args in self.faults:
            if kind == "txfail" and self.samples >= args[0]:
                self.injected["send_failed"] = self.injected.get("send_failed", 0) + 1
                raise can.CanOperationError("injected send failure (txfail)")
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self.bus.recv(left)
            if msg is None:
                return None
            out = self._apply(msg)
            if out is not None:
                return out
            # swallowed: read on (non-blocking once the deadline has passed)

    def _apply(self, msg: can.Message) -> can.Message | None:
        self.frames += 1
        is_daq = msg.arbitration_id in DAQ_IDS
        sample = self.samples
        if msg.arbitration_id == BODY_ID:
            self.samples += 1
        for kind, args in self.faults:
            if kind == "silence" and sample >= args[0]:
                self.injected["swallowed"] += 1
                return None
            if kind == "dropout" and is_daq and args[0] <= sample < args[0] + args[1]:
                self.injected["swallowed"] += 1
                return None
            if kind == "corrupt" and len(msg.data):
                n = args[0]
                hit = (self.frames % int(n) == 0) if n >= 1 else (self.rng.random() < n)
                if hit:
                    data = bytearray(msg.data)
                    data[0] ^= 0x01
                    msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                                      timestamp=msg.timestamp, is_extended_id=msg.is_extended_id,
                                      dlc=msg.dlc, channel=msg.channel)
                    self.injected["corrupted"] += 1
        return msg
