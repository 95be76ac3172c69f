"""Replay a run log through the controller: the frames the loop received, with the times the
loop logged, go through a fresh codec and core built from the logged run configuration; the
commands it computes are encoded and compared, byte for byte, with the frames the loop sent.

This works because the loop owns time and logs every input the core saw (raw frames with
their receive time, missed-period ticks, partial-sample flushes, stop and fail events); the
core and the laws read no clock and draw no random numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can

from rig import CORNERS
from rig.errors import RigError
from rig.logs.mcaplog import LogData, read_log
from rig.wire.codec import Codec

DRIVE_SIGNALS = tuple(f"POST_SETPOINT_{c}" for c in CORNERS)
CURRENT_SIGNALS = tuple(f"COIL_CURRENT_{c}" for c in CORNERS)


@dataclass
class ReplayResult:
    """``replayed`` and ``logged``: the transmitted frames as (arbitration id, data bytes);
    ``mismatches``: indices where they differ (plus a length difference, if any)."""

    replayed: list[tuple[int, bytes]] = field(default_factory=list)
    logged: list[tuple[int, bytes]] = field(default_factory=list)

    @property
    def mismatches(self) -> list[int]:
        n = min(len(self.replayed), len(self.logged))
        bad = [i for i in range(n) if self.replayed[i] != self.logged[i]]
        if len(self.replayed) != len(self.logged):
            bad.append(n)
        return bad

    @property
    def identical(self) -> bool:
        return not self.mismatches and bool(self.logged)


def replay_log(data: LogData | str | Path) -> ReplayResult:
    """Replay a log (a path or a LogData already read); see the module docstring."""
    from rig.loop.run import RunConfig, build_core

    if not isinstance(data, LogData):
        data = read_log(data)
    cfg_dict = data.config.get("config")
    if not cfg_dict:
        raise RigError("log has no run configuration; cannot replay")
    cfg_dict = dict(cfg_dict)
    cfg_dict["inject"] = tuple(cfg_dict.get("inject", ()))
    cfg = RunConfig(**cfg_dict)
    core, _profile, _controls = build_core(cfg)
    codec = Codec()
    result = ReplayResult()
    out = result.replayed

    def send(name: str, values: dict) -> None:
        msg = codec.encode(name, values)
        out.append((msg.arbitration_id, bytes(msg.data)))

    def emit(cmd) -> None:
        send("RIG_HEARTBEAT", {"MODE": int(cmd.mode)})
        send("RIG_DRIVE_CMD", dict(zip(DRIVE_SIGNALS, cmd.drive)))
        values = dict(zip(CURRENT_SIGNALS, cmd.currents))
        values["SAMPLE_ECHO"] = cmd.echo
        send("RIG_DAMPER_CMD", values)

    seen_sample = False
    records = data.records
    # the loop checks frame age in real time only (rig.loop.shell)
    age_check = not any(rec.get("kind") == "start" and rec.get("clock") == "lockstep"
                        for _t, rec in records.get("event", []))
    for kind, index in data.order:
        if kind == "frame":
            fr = data.frames[index]
            if fr.direction == "tx":
                result.logged.append((fr.arbitration_id, fr.data))
                continue
            msg = can.Message(arbitration_id=fr.arbitration_id, data=fr.data, timestamp=fr.timestamp,
                              is_extended_id=False)
            frame = codec.decode(msg, fr.t if age_check else None)
            if frame is None:
                continue
            sample = core.on_frame(frame, fr.t)
            if sample is not None:
                seen_sample = True
                emit(core.on_sample(sample))
        elif kind == "event":
            t, rec = records["event"][index]
            what = rec.get("kind")
            if what == "drain":
                break  # frames logged after the run: the core never saw them
            if what == "flush":
                emit(core.on_sample(core.flush_sample(t)))
            elif what == "idle_tick":
                send("RIG_HEARTBEAT", {"MODE": int(core.safety.mode)})
            elif what == "stop":
                core.stop("interrupted", f"interrupted by {rec.get('why')}")
            elif what == "fail":
                core.fail(rec.get("reason", "fail"), rec.get("message", ""))
                if not seen_sample:
                    core.done = True
        elif kind == "command":
            _t, rec = records["command"][index]
            if rec.get("kind") == "missed":
                emit(core.on_missed())
    return result
