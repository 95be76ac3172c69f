"""Replay a run log through the controller: the inputs the loop logged go, at the times it
logged, into a fresh core (rig.loop.core) built from the logged run configuration, and the
frames it says to send are compared, byte for byte, with the frames the loop sent.

No policy here: the core decides everything (samples, modes, commands, deadlines). This
module only turns the log back into the core's inputs:

- a received frame: decoded by a fresh codec (the stale check in real time only, as the
  shell does) and given to ``on_frame``, or to ``on_drop`` when refused; a second sender
  (a RIG_* frame from the bus, interleaved counters) is a fault (``on_fault``), as in the shell;
- a ``start``, ``stop`` or ``fail`` event the shell logged (a fault it found: wall-time
  limit, send error): ``start``, ``on_stop``, ``on_fault``/``on_send_error``;
- a deadline: the shell logs none of its own, but every deadline that did anything left a
  record the core makes only there (a ``missed`` command, an ``idle_tick``, a ``flush`` the
  frames before it do not explain, a ``fail`` in CORE_FAILS): at the first such record that
  the core has not produced yet, it gets ``on_deadline`` at that record's time.

Times: a lockstep log's record time is simulated; the loop's own time is the record's
``wall_time`` (rig.logs.mcaplog), used where present. Replay stops at the ``drain`` event
(frames logged after the run: the core never saw them).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can

from rig.errors import RigError
from rig.logs.mcaplog import LogData, read_log
from rig.loop.core import CORE_FAILS, Output
from rig.loop.shell import integrity_message, own_frame_detail, rig_name, second_sender
from rig.wire.codec import Codec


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


def _deadline_mark(kind: str, rec: dict) -> str | None:
    """The deadline-only output a log record shows, if any (module doc)."""
    if kind == "command":
        return "missed" if rec.get("kind") == "missed" else None
    if kind != "event":
        return None
    what = rec.get("kind")
    if what in ("idle_tick", "flush"):
        return what
    if what == "fail" and rec.get("reason") in CORE_FAILS:
        return f"fail:{rec['reason']}"
    return None


def _marks(out: Output) -> list[str]:
    """The deadline marks of a core output (what its log records would show)."""
    marks = ["flush"] if out.flushed else []
    if out.command is not None and out.sample is None:
        marks.append("missed")
    for ev in out.events:
        if ev.kind == "idle_tick":
            marks.append("idle_tick")
        elif ev.kind == "fail":
            marks.append(f"fail:{ev.fields.get('reason')}")
    return marks


def replay_log(data: LogData | str | Path) -> ReplayResult:
    """Replay a log (a path or a LogData already read); see the module docstring."""
    from rig.loop.run import RunConfig, build_core

    if not isinstance(data, LogData):
        data = read_log(data, topics=("event", "command"))  # the frames, events, commands and their order
    cfg_dict = data.config.get("config")
    if not cfg_dict:
        raise RigError("log has no run configuration; cannot replay")
    cfg_dict = dict(cfg_dict)
    cfg_dict["inject"] = tuple(cfg_dict.get("inject", ()))
    cfg = RunConfig(**cfg_dict)
    codec = Codec()
    core, _profile, _controls = build_core(cfg, codec)
    names = {codec.frame_id(name): name for name in codec.names}
    age_check = not core.lockstep  # as the shell (rig.loop.shell)
    result = ReplayResult()
    expected: Counter[str] = Counter()  # deadline marks the core produced, not yet met in the log

    def take(out: Output) -> None:
        result.replayed.extend((msg.arbitration_id, bytes(msg.data)) for msg in out.frames)
        expected.update(_marks(out))

    now = 0.0  # the time of the frame being decoded (a fault the codec finds in it)

    def integrity(name: str, detail: str) -> None:  # as the shell: SAFE
        take(core.on_fault("bus_integrity", integrity_message(name, detail), now, "bus_integrity"))

    codec.on_integrity = integrity

    records = data.records
    for kind, index in data.order:
        if kind == "frame":
            fr = data.frames[index]
            if fr.direction == "tx":
                result.logged.append((fr.arbitration_id, fr.data))
                continue
            msg = can.Message(arbitration_id=fr.arbitration_id, data=fr.data, timestamp=fr.timestamp,
                              is_extended_id=fr.is_extended_id)
            name = rig_name(msg, names)
            now = fr.t
            if second_sender(msg, name):
                integrity(str(name), own_frame_detail(str(name)))
                continue
            frame = codec.decode(msg, now if age_check else None)
            take(core.on_drop(name, now) if frame is None else core.on_frame(frame, now))
            continue
        if kind not in ("event", "command"):
            continue
        rec_t, rec = records[kind][index]
        t = rec.get("wall_time", rec_t)
        mark = _deadline_mark(kind, rec)
        if mark is not None:
            if expected[mark] <= 0:
                gone = rec.get("message") if mark == "fail:lost_plant" else None
                take(core.on_deadline(t, gone))
            expected[mark] -= 1
            continue
        if kind != "event":
            continue
        what = rec.get("kind")
        if what == "drain":
            break  # frames logged after the run: the core never saw them
        if what == "start":
            take(core.start(t))
        elif what == "stop":
            take(core.on_stop(str(rec.get("why")), t))
        elif what == "fail":
            reason, message = str(rec.get("reason", "fail")), str(rec.get("message", ""))
            take(core.on_send_error(message, t) if reason == "bus_error" else core.on_fault(reason, message, t))
    return result
