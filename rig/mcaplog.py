"""MCAP run log: writer used by the loop, reader used by `rig report` and replay.

Layout of a log (every message is JSON, schema encoding ``jsonschema``, so Foxglove plots it):

- ``/can/<interface>/<channel>`` (e.g. ``/can/rigvbus/rig0``): every CAN frame sent and
  received, raw. Record: ``timestamp`` [s, bus time base], ``arbitration_id``, ``data`` (hex),
  ``dlc``, ``is_extended_id``, ``direction`` ("rx" or "tx"). Frames the codec rejected are
  logged too (the raw channel is what an external reader counts).
- ``/rig/sample``: the decoded DAQ sample (SI units, flat ``SIGNAL_CORNER`` keys).
- ``/rig/estimate``: the estimator state per corner.
- ``/rig/force``: the wanted damper force per corner [N].
- ``/rig/command``: what the loop sent (mode, coil currents [A], post setpoints [m]).
- ``/rig/status``: decoded DRV_STATUS / SHAKER_STATUS.
- ``/rig/event``: state transitions and one-line messages.
- ``/rig/run``: the run configuration (first message) and the run summary (last message).
  The configuration is also stored as an MCAP metadata record named ``run``.

Kill -9 safety: chunks are small, and the writer closes the current
chunk and flushes the file at least every ``flush_period`` seconds of log time, so a killed run leaves every
complete chunk readable with :func:`read_log` (a footer-less file is read with
``NonSeekingReader``; its ``EndOfFile`` is caught).
"""
from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from rig.errors import RigError

RAW_SCHEMA = {
    "title": "rig.CanFrame",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "bus time stamp [s]"},
        "arbitration_id": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "hex"},
        "dlc": {"type": "integer"},
        "is_extended_id": {"type": "boolean"},
        "direction": {"type": "string", "enum": ["rx", "tx"]},
    },
}

TOPICS = ("sample", "estimate", "force", "command", "status", "event", "run")


def raw_topic(bus_spec: str) -> str:
    """MCAP topic for raw frames of a bus spec ``INTERFACE:CHANNEL`` -> ``/can/INTERFACE/CHANNEL``."""
    interface, _, channel = bus_spec.partition(":")
    channel = channel.strip("/").replace(":", "_") or "default"
    return f"/can/{interface or 'bus'}/{channel}"


def _json_type(value: Any) -> dict:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, (list, tuple)):
        return {"type": "array"}
    if isinstance(value, dict):
        return {"type": "object"}
    return {}


def _schema_for(topic: str, record: dict) -> dict:
    """JSON schema of a channel from its first record (every key a property; Foxglove plots
    the numeric ones). Later records may add keys (additionalProperties)."""
    return {"title": f"rig.{topic}", "type": "object",
            "properties": {k: _json_type(v) for k, v in record.items()}, "additionalProperties": True}


class McapLog:
    """Append-only MCAP writer for one run.

    ``bus_spec`` names the raw frame channel; ``run_config`` is stored as the first ``/rig/run``
    message and as metadata. Times are passed in by the caller (the loop owns the clock)
    in seconds; they are stored as integer nanoseconds.
    """

    def __init__(self, path: str | Path, bus_spec: str, run_config: dict[str, Any],
                 chunk_size: int = 16 * 1024, flush_period: float = 0.2,
                 start_time: float = 0.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RigError(f"cannot write log {self.path}: {exc.strerror}") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._writer.start(profile="", library="rig")
        self._flush_period_ns = int(flush_period * 1e9)
        self._last_flush_ns: int | None = None
        self.raw_topic = raw_topic(bus_spec)
        raw_schema = self._writer.register_schema("rig.CanFrame", "jsonschema",
                                                  json.dumps(RAW_SCHEMA).encode())
        self._raw_channel = self._writer.register_channel(self.raw_topic, "json", raw_schema,
                                                          metadata={"bus": bus_spec})
        self._channels: dict[str, int] = {}  # registered at each topic's first record
        self._seq = 0
        self.frames_logged = 0
        self.closed = False
        self.defer = False
        """When True, records are held in memory until ``commit()``: the real-time loop sets it
        so that no chunk is written between a sample's last frame and the command it sends."""
        self._held: list[tuple[int, int, bytes]] = []
        self._writer.add_metadata("run", {k: json.dumps(v) if not isinstance(v, str) else v
                                          for k, v in run_config.items()})
        self.write("run", start_time, {"kind": "config", **run_config})

    # -- hot path ---------------------------------------------------------------------------
    def frame(self, t: float, arbitration_id: int, data: bytes | bytearray, direction: str,
              timestamp: float | None = None, is_extended_id: bool = False) -> None:
        """Log one raw frame. ``t`` is the loop's time [s] (log time); ``timestamp`` the bus's."""
        ts = t if timestamp is None else timestamp
        ext = "true" if is_extended_id else "false"
        rec = (f'{{"timestamp":{ts!r},"arbitration_id":{arbitration_id:d},"data":"{bytes(data).hex()}",'
               f'"dlc":{len(data):d},"is_extended_id":{ext},"direction":"{direction}"}}')
        self._add(self._raw_channel, t, rec.encode())
        self.frames_logged += 1

    def write(self, topic: str, t: float, record: dict[str, Any]) -> None:
        """Log one JSON record on ``/rig/<topic>`` at loop time ``t`` [s]."""
        channel = self._channels.get(topic)
        if channel is None:
            if topic not in TOPICS:
                raise ValueError(f"unknown log topic {topic!r}")
            schema = self._writer.register_schema(f"rig.{topic}", "jsonschema",
                                                  json.dumps(_schema_for(topic, record)).encode())
            channel = self._channels[topic] = self._writer.register_channel(f"/rig/{topic}", "json", schema)
        self._add(channel, t, json.dumps(record, separators=(",", ":")).encode())

    def _add(self, channel: int, t: float, data: bytes) -> None:
        ns = max(int(t * 1e9), 0)
        if self.defer:
            self._held.append((channel, ns, data))
        else:
            self._write(channel, ns, data)

    def _write(self, channel: int, ns: int, data: bytes) -> None:
        self._seq += 1
        self._writer.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=self._seq)
        if self._last_flush_ns is None:
            self._last_flush_ns = ns
        elif ns - self._last_flush_ns >= self._flush_period_ns:
            self.flush()
            self._last_flush_ns = ns

    def commit(self) -> None:
        """Write the records held while ``defer`` was set, in order (chunks, periodic flush)."""
        held, self._held = self._held, []
        for channel, ns, data in held:
            self._write(channel, ns, data)

    def flush(self) -> None:
        """Close the current chunk so that it reaches the file (survives kill -9)."""
        finalize = getattr(self._writer, "_Writer__finalize_chunk", None)
        if finalize is not None:
            finalize()
        self._file.flush()

    def abandon(self) -> None:
        """After a write error: close the file without writing anything more (the writer's
        state is unknown; what was flushed before stays readable as a footer-less log)."""
        self.closed = True
        self._held = []
        try:
            self._file.close()
        except OSError:
            pass

    def close(self, summary: dict[str, Any] | None = None, t: float = 0.0) -> None:
        """Write the summary record (if any), the MCAP footer, and close the file."""
        if self.closed:
            return
        self.defer = False
        self.commit()
        if summary is not None:
            self.write("run", t, {"kind": "summary", **summary})
        self._writer.finish()
        self._file.flush()
        self._file.close()
        self.closed = True


# -- reader -------------------------------------------------------------------------------
@dataclass
class RawFrame:
    """One logged CAN frame: loop time ``t`` [s], bus ``timestamp`` [s], id, data, direction."""

    t: float
    timestamp: float
    arbitration_id: int
    data: bytes
    direction: str


@dataclass
class LogData:
    """Everything in a run log, in write order. ``complete`` is False for a log without footer
    (a killed run); ``records[topic]`` is a list of (t [s], dict)."""

    raw_topic: str | None = None
    frames: list[RawFrame] = field(default_factory=list)
    records: dict[str, list[tuple[float, dict]]] = field(default_factory=dict)
    complete: bool = True
    order: list[tuple[str, int]] = field(default_factory=list)

    @property
    def config(self) -> dict:
        """The run configuration (first ``/rig/run`` record), or {} if it is missing."""
        for _, rec in self.records.get("run", []):
            if rec.get("kind") == "config":
                return rec
        return {}

    @property
    def summary(self) -> dict | None:
        """The run summary (last ``/rig/run`` record), or None for a killed run."""
        for _, rec in reversed(self.records.get("run", [])):
            if rec.get("kind") == "summary":
                return rec
        return None

    def topic(self, name: str) -> list[tuple[float, dict]]:
        """Records of ``/rig/<name>`` (empty list when absent)."""
        return self.records.get(name, [])


def iter_log(path: str | Path) -> Iterator[tuple[str, float, bytes]]:
    """Yield (topic, log time [s], payload) of every complete message in write order.

    Works on a log without footer; stops quietly at the first incomplete record.
    Sets nothing; raises RigError if the file is not an MCAP file.
    """
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RigError(f"cannot read log {path}: {exc.strerror}") from None
    with f:
        reader = NonSeekingReader(f)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                yield channel.topic, message.log_time * 1e-9, message.data
        except EndOfFile:
            return
        except McapError as exc:
            if f.tell() <= 8:
                raise RigError(f"{path} is not an MCAP log ({exc})") from None
            return
        except Exception:  # a torn record at the end of a killed log
            return


def _has_footer(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 16:
            return False
        f.seek(-8, 2)
        return f.read(8) == b"\x89MCAP0\r\n"


def read_log(path: str | Path) -> LogData:
    """Read a run log written by :class:`McapLog` (complete or cut by kill -9)."""
    path = Path(path)
    if not path.exists():
        raise RigError(f"log {path} does not exist")
    if not path.is_file():
        raise RigError(f"log {path} is not a regular file (a directory or a device): give an MCAP log file")
    if path.stat().st_size < 8:
        raise RigError(f"{path} is not an MCAP log ({path.stat().st_size} bytes, shorter than the MCAP magic)")
    data = LogData(complete=_has_footer(path))
    for topic, t, payload in iter_log(path):
        if topic.startswith("/can/"):
            rec = json.loads(payload)
            data.raw_topic = topic
            data.order.append(("frame", len(data.frames)))
            data.frames.append(RawFrame(t, rec["timestamp"], rec["arbitration_id"],
                                        bytes.fromhex(rec["data"]), rec["direction"]))
        elif topic.startswith("/rig/"):
            name = topic[5:]
            lst = data.records.setdefault(name, [])
            data.order.append((name, len(lst)))
            lst.append((t, json.loads(payload)))
    return data
