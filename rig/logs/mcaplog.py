"""MCAP run log: writer used by the loop, reader used by `rig report` and replay.

Layout of a log (every message is JSON, schema encoding ``jsonschema``, so Foxglove plots it;
chunks compressed with zstd):

- ``/can/<interface>/<channel>`` (e.g. ``/can/rigvbus/rig0``): every CAN frame sent and
  received, raw, one message per frame. Record: ``timestamp`` [s, bus time base: wall clock],
  ``arbitration_id``, ``data`` (the payload bytes, base64: a JSON string with
  ``"contentEncoding": "base64"`` in the schema, the way Foxglove's own JSON schemas carry
  ``bytes`` fields, so Foxglove shows a byte array; logs written before this format carry hex
  text, and :func:`read_log` reads both), ``dlc``, ``is_extended_id``, ``direction`` ("rx" or
  "tx"). Frames the codec rejected are logged too (the raw channel is what an external reader
  counts). Nothing else is under ``/can``.
- ``/rig/sample``: the decoded DAQ sample (SI units, flat ``SIGNAL_CORNER`` keys).
- ``/rig/estimate``: the estimator state per corner.
- ``/rig/force``: the wanted damper force per corner [N].
- ``/rig/command``: what the loop sent (mode, coil currents [A], post setpoints [m]).
- ``/rig/status``: decoded DRV_STATUS / SHAKER_STATUS (measured coil currents [A]).
- ``/rig/event``: state transitions and one-line messages.
- ``/rig/counts``: codec drops by reason and saturated samples by signal (running totals).
- ``/rig/run``: the run configuration (first message) and the run summary (last message).
  The configuration is also stored as an MCAP metadata record named ``run``.

Every field's JSON schema property has a ``description`` ending in its unit in brackets and,
for physical quantities, a ``unit`` keyword (SI: the DBC's units converted as rig.wire.codec does).

Times: log time is the loop's clock (real time), or simulated time in lockstep: the loop sets
:attr:`McapLog.sim_time`, and then every message's ``publish_time`` (and a ``wall_time`` field
[s] in each ``/rig/`` record) keeps the wall clock, so a 20 s lockstep run spans 20 s.

Kill -9 safety: the writer closes the current chunk and flushes the file at least every
``flush_period`` seconds of wall time, so a killed run leaves every complete chunk readable
with :func:`read_log` (rig.logs.scan reads the chunks itself and stops at the first
incomplete record; :func:`read_log_stock`, the mcap library's ``NonSeekingReader``, reads
the same). :func:`repair` (``rig log repair``) rewrites such a log into a complete MCAP that
any reader opens with its defaults.
"""
from __future__ import annotations

import binascii
import functools
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from rig import CORNERS
from rig.errors import RigError
from rig.logs.scan import RunRecords
from rig.logs.writer import open_log_file

if TYPE_CHECKING:
    import numpy as np

RAW_SCHEMA = {
    "title": "rig.CanFrame",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "unit": "s",
                      "description": "bus time stamp (wall clock, epoch) [s]"},
        "arbitration_id": {"type": "integer", "description": "CAN identifier [1]"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "payload bytes [1]"},
        "dlc": {"type": "integer", "description": "data length [byte]"},
        "is_extended_id": {"type": "boolean", "description": "29-bit identifier [1]"},
        "direction": {"type": "string", "enum": ["rx", "tx"], "description": "received or sent [1]"},
    },
}

TOPICS = ("sample", "estimate", "force", "command", "status", "event", "counts", "run")

# Units of the /rig/ record fields that are not DBC signals, by key prefix (first match).
_KEY_UNITS: tuple[tuple[str, str, str], ...] = (
    ("deflection_rate_", "m/s", "estimated suspension deflection rate"),
    ("body_disp_", "m", "estimated body displacement"),
    ("body_vel_", "m/s", "estimated body velocity"),
    ("deflection_", "m", "estimated suspension deflection"),
    ("current_", "A", "coil current commanded"),
    ("drive_", "m", "post displacement setpoint"),
    ("latency_s", "s", "sample-to-command latency"),
    ("wall_time", "s", "wall clock when logged (epoch)"),
)


@functools.cache
def _dbc_units() -> dict[str, tuple[str, str]]:
    """DBC signal name -> (SI unit or '', message name), from the DBC through rig.wire.codec."""
    from rig.wire.codec import Codec

    codec = Codec()
    out: dict[str, tuple[str, str]] = {}
    for name in codec.names:
        for sig in codec.message(name).signals:
            out.setdefault(sig.name, (codec.si_unit(name, sig.name), name))
    return out


def field_unit(topic: str, key: str) -> tuple[str, str]:
    """(SI unit, description) of field ``key`` of ``/rig/<topic>``; unit '' when unitless."""
    dbc = _dbc_units()
    if key in dbc:
        unit, msg = dbc[key]
        return unit, f"{key} ({msg})"
    if topic == "force" and key in CORNERS:
        return "N", f"wanted damper force {key}"
    for prefix, unit, what in _KEY_UNITS:
        if key.startswith(prefix):
            return unit, f"{what} {key[len(prefix):]}".strip()
    return "", key.replace("_", " ")


def _extra_keys(topic: str) -> list[str]:
    """Fields a topic's later records may carry beyond its first record's."""
    if topic == "status":
        return [k for k, (_u, m) in _dbc_units().items()
                if m in ("DRV_STATUS", "SHAKER_STATUS") and k not in ("COUNTER", "CRC")]
    if topic == "command":
        return ["latency_s"]
    return []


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


def _property(topic: str, key: str, value: Any) -> dict:
    prop = _json_type(value)
    unit, what = field_unit(topic, key)
    if unit:
        prop["unit"] = unit
    prop["description"] = f"{what} [{unit or '1'}]"
    return prop


def schema_for(topic: str, record: dict) -> dict:
    """JSON schema of ``/rig/<topic>`` from its first record: every key a property with its
    unit (Foxglove plots the numeric ones); later records may add keys (additionalProperties)."""
    props = {k: _property(topic, k, v) for k, v in record.items()}
    for key in _extra_keys(topic):
        if key not in props:
            props[key] = _property(topic, key, 0.0)
    return {"title": f"rig.{topic}", "type": "object", "properties": props,
            "additionalProperties": True}


def raw_topic(bus_spec: str) -> str:
    """MCAP topic for raw frames of a bus spec ``INTERFACE:CHANNEL`` -> ``/can/INTERFACE/CHANNEL``."""
    interface, _, channel = bus_spec.partition(":")
    channel = channel.strip("/").replace(":", "_") or "default"
    return f"/can/{interface or 'bus'}/{channel}"


class LogListener(Protocol):
    """Gets every channel and message the log writes (in this process)."""

    def channel(self, channel_id: int, topic: str, schema_name: str, schema: bytes) -> None: ...

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None: ...


CHUNK_SIZE = 256 * 1024
"""Uncompressed chunk size [bytes]. Chunks this large compress about 10x with zstd (16 KiB
chunks about 5x); the wall-clock flush (``flush_period``) closes a chunk earlier."""


class McapLog:
    """Append-only MCAP writer for one run (zstd-compressed chunks).

    ``bus_spec`` names the raw frame channel; ``run_config`` is stored as the first ``/rig/run``
    message and as metadata. Times are passed in by the caller (the loop owns the clock)
    in seconds; they are stored as integer nanoseconds. ``path`` None keeps no file (a live
    view without a log). ``process`` True writes through a writer process (rig.logs.writer:
    compression and I/O off the loop's core and GIL), which also serves the live view on
    ``live_port`` (0: any free port; :attr:`live_port` tells which).
    """

    def __init__(self, path: str | Path | None, bus_spec: str, run_config: dict[str, Any],
                 chunk_size: int = CHUNK_SIZE, flush_period: float = 0.25,
                 start_time: float = 0.0, compression: str = "zstd", process: bool = False,
                 live_port: int | None = None):
        from rig.logs.writer import InlineBackend, ProcessBackend

        self.path = None if path is None else Path(path)
        self._backend: Any
        if process or live_port is not None:
            self._backend = ProcessBackend(path, chunk_size, flush_period, live_port, compression,
                                           first_channel=(raw_topic(bus_spec), "rig.CanFrame",
                                                          json.dumps(RAW_SCHEMA).encode()))
        else:
            self._backend = InlineBackend(path, chunk_size, compression)
        self.live_port: int | None = getattr(self._backend, "live_port", None)
        self._flush_period_ns = int(flush_period * 1e9)
        self._last_flush_ns: int | None = None
        self.raw_topic = raw_topic(bus_spec)
        self._listeners: list[LogListener] = []
        self._registered: list[tuple[int, str, str, bytes]] = []
        self._raw_channel = self._register(self.raw_topic, "rig.CanFrame", RAW_SCHEMA,
                                           metadata={"bus": bus_spec})
        self._channels: dict[str, int] = {}  # registered at each topic's first record
        self.frames_logged = 0
        self.closed = False
        self.sim_ns: int | None = None
        """Simulated time [ns] (lockstep): when set it is the log time of every record, and the
        time passed in (wall clock) goes to publish_time and each /rig/ record's wall_time."""
        self.defer = False
        """When True, records are held in memory until ``commit()``: the real-time loop sets it
        so that no chunk is written between a sample's last frame and the command it sends."""
        self._held: list[tuple[int, int, int, bytes]] = []
        self._backend.metadata("run", {k: json.dumps(v) if not isinstance(v, str) else v
                                       for k, v in run_config.items()})
        self.write("run", start_time, {"kind": "config", **run_config})

    @property
    def sim_time(self) -> float | None:
        """:attr:`sim_ns` in s (None: log time is the time passed in)."""
        return None if self.sim_ns is None else self.sim_ns * 1e-9

    @sim_time.setter
    def sim_time(self, t: float | None) -> None:
        self.sim_ns = None if t is None else max(0, round(t * 1e9))

    def _register(self, topic: str, schema_name: str, schema: dict, metadata=None) -> int:
        data = json.dumps(schema).encode()
        cid = self._backend.channel(topic, schema_name, data, metadata or {})
        self._registered.append((cid, topic, schema_name, data))
        for listener in self._listeners:
            listener.channel(cid, topic, schema_name, data)
        return cid

    def add_listener(self, listener: LogListener) -> None:
        """Tee every channel (those registered so far at once) and message to ``listener``."""
        self._listeners.append(listener)
        for reg in self._registered:
            listener.channel(*reg)

    # -- hot path ---------------------------------------------------------------------------
    def frame(self, t: float, arbitration_id: int, data: bytes | bytearray, direction: str,
              timestamp: float | None = None, is_extended_id: bool = False) -> None:
        """Log one raw frame. ``t`` is the loop's time [s]; ``timestamp`` the bus's."""
        ts = t if timestamp is None else timestamp
        ext = "true" if is_extended_id else "false"
        b64 = binascii.b2a_base64(data, newline=False).decode()
        rec = (f'{{"timestamp":{ts!r},"arbitration_id":{arbitration_id:d},"data":"{b64}",'
               f'"dlc":{len(data):d},"is_extended_id":{ext},"direction":"{direction}"}}')
        self._add(self._raw_channel, t, rec.encode())
        self.frames_logged += 1

    def write(self, topic: str, t: float, record: dict[str, Any]) -> None:
        """Log one JSON record on ``/rig/<topic>`` at loop time ``t`` [s]."""
        if self.sim_ns is not None:
            record = {**record, "wall_time": t}
        channel = self._channels.get(topic)
        if channel is None:
            if topic not in TOPICS:
                raise ValueError(f"unknown log topic {topic!r}")
            channel = self._channels[topic] = self._register(f"/rig/{topic}", f"rig.{topic}",
                                                             schema_for(topic, record))
        self._add(channel, t, json.dumps(record, separators=(",", ":")).encode())

    def _add(self, channel: int, t: float, data: bytes) -> None:
        pub = int(t * 1e9) if t > 0 else 0
        ns = self.sim_ns
        if ns is None:
            ns = pub
        if self.defer:
            self._held.append((channel, ns, pub, data))
        else:
            self._write(channel, ns, pub, data)

    def _write(self, channel: int, ns: int, pub: int, data: bytes) -> None:
        self._backend.message(channel, ns, pub, data)
        for listener in self._listeners:
            listener.message(channel, ns, data)
        if self._last_flush_ns is None:
            self._last_flush_ns = pub
        elif pub - self._last_flush_ns >= self._flush_period_ns:
            self.flush()
            self._last_flush_ns = pub

    def commit(self) -> None:
        """Write the records held while ``defer`` was set, in order (chunks, periodic flush)."""
        held, self._held = self._held, []
        write = self._write
        for channel, ns, pub, data in held:
            write(channel, ns, pub, data)
        self._backend.committed()

    def flush(self) -> None:
        """Close the current chunk so that it reaches the file (survives kill -9)."""
        self._backend.sync()

    def abandon(self) -> None:
        """After a write error: close the file without writing anything more (the writer's
        state is unknown; what was flushed before stays readable as a footer-less log)."""
        self.closed = True
        self._held = []
        self._backend.abandon()

    def close(self, summary: dict[str, Any] | None = None, t: float = 0.0) -> None:
        """Write the summary record (if any), the MCAP footer, and close the file."""
        if self.closed:
            return
        self.closed = True
        self.defer = False
        self.commit()
        if summary is not None:
            self.write("run", t, {"kind": "summary", **summary})
        self._backend.finish()


# -- reader -------------------------------------------------------------------------------
@dataclass(slots=True)
class RawFrame:
    """One logged CAN frame: log time ``t`` [s], bus ``timestamp`` [s], id, data, direction."""

    t: float
    timestamp: float
    arbitration_id: int
    data: bytes
    direction: str
    is_extended_id: bool = False
    log_ns: int = 0
    """log time [ns] exactly (``t`` is a float of ~0.2 us resolution at epoch times)"""


@dataclass
class LogData(RunRecords):
    """Everything in a run log, in write order. ``complete`` is False for a log without footer
    (a killed run); ``records[topic]`` is a list of (t [s], dict)."""

    raw_topic: str | None = None
    frames: list[RawFrame] = field(default_factory=list)
    records: dict[str, list[tuple[float, dict]]] = field(default_factory=dict)
    complete: bool = True
    order: list[tuple[str, int]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    """messages per topic (``/can/...``, ``/rig/...``), decoded or not"""

    @property
    def frame_count(self) -> int:
        """Raw frames in the log (every ``/can/`` topic), decoded or not."""
        if not self.counts:
            return len(self.frames)
        return sum(n for t, n in self.counts.items() if t.startswith("/can/"))

    def topic(self, name: str) -> list[tuple[float, dict]]:
        """Records of ``/rig/<name>`` (empty list when absent)."""
        return self.records.get(name, [])


def _open_for_reading(path: str | Path):
    path = Path(path)
    if not path.exists():
        raise RigError(f"log {path} does not exist")
    if not path.is_file():
        raise RigError(f"log {path} is not a regular file")
    try:
        return open(path, "rb")
    except OSError as exc:
        raise RigError(f"cannot read log {path}: {exc.strerror}") from None


def _check_magic(f, path) -> None:
    head = f.read(8)
    f.seek(0)
    if head != b"\x89MCAP0\r\n":
        raise RigError(f"{path} is not an MCAP log")


def iter_log(path: str | Path, with_schema: bool = False) -> Iterator[tuple]:
    """Yield (topic, log time [s], payload) of every complete message in write order (with
    ``with_schema``: (topic, log time [ns], payload, schema data bytes)).

    Works on a log without footer; stops quietly at the first incomplete record.
    Raises RigError if the file is not an MCAP file.
    """
    f = _open_for_reading(path)
    with f:
        _check_magic(f, path)
        reader = NonSeekingReader(f)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if with_schema:  # (topic, log time [ns], payload, schema data)
                    yield channel.topic, message.log_time, message.data, \
                        (schema.data if schema is not None else b"")
                else:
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


@functools.lru_cache(maxsize=16)
def _base64_data(schema: bytes) -> bool:
    """True when a raw-frame schema says its ``data`` is base64 (else hex: logs before it)."""
    try:
        prop = json.loads(schema)["properties"]["data"]
    except (ValueError, KeyError, TypeError):
        return False
    return prop.get("contentEncoding") == "base64"


def check_readable(path: str | Path) -> None:
    """RigError (one line) unless ``path`` is a regular file that starts with the MCAP magic."""
    path = Path(path)
    if not path.exists():
        raise RigError(f"log {path} does not exist")
    if not path.is_file():
        raise RigError(f"log {path} is not a regular file (a directory or a device): give an MCAP log file")
    if path.stat().st_size < 8:
        raise RigError(f"{path} is not an MCAP log ({path.stat().st_size} bytes, shorter than the MCAP magic)")
    f = _open_for_reading(path)
    with f:
        _check_magic(f, path)


def read_log(path: str | Path, topics: Iterable[str] | None = None, frames: bool = True,
             order: bool = True) -> LogData:
    """Read a run log written by :class:`McapLog` (complete or cut by kill -9; this format or
    the one before it, with hex frame data), in write order.

    ``topics``: the ``/rig/`` topics to decode (default all; ``run`` is always read);
    ``frames`` False leaves the raw frames undecoded; ``order`` False skips
    :attr:`LogData.order` (replay needs it). :attr:`LogData.counts` has the number of
    messages of every topic either way. Fast path: rig.logs.scan (message indexes, one JSON
    decode per topic and chunk); :func:`read_log_stock` is the mcap library's reader.
    """
    import numpy as np

    from rig.logs.scan import Scan, has_footer, loads_many

    check_readable(path)
    path = Path(path)
    wanted = None if topics is None else {*topics, "run"}
    data = LogData(complete=has_footer(path))
    a2b = binascii.a2b_base64
    frames_out, order_out, records = data.frames, data.order, data.records
    scan = Scan(path)
    for batches in scan.chunks():
        names: list[str] = []
        firsts: list[int] = []
        offsets: list[np.ndarray] = []
        for b in batches:
            topic = b.channel.topic
            if topic.startswith("/can/"):
                data.raw_topic = topic
                if not frames:
                    continue
                ns = b.log_ns()
                recs = loads_many(b.payloads(), topic)
                first = len(frames_out)
                b64 = _base64_data(b.channel.schema)
                for n, t, rec in zip(ns.tolist(), (ns * 1e-9).tolist(), recs):
                    raw = a2b(rec["data"]) if b64 else bytes.fromhex(rec["data"])
                    frames_out.append(RawFrame(t, rec["timestamp"], rec["arbitration_id"], raw,
                                               rec["direction"], bool(rec.get("is_extended_id", False)), n))
                name = "frame"
            elif topic.startswith("/rig/"):
                name = topic[5:]
                if wanted is not None and name not in wanted:
                    continue
                lst = records.setdefault(name, [])
                first = len(lst)
                lst.extend(zip((b.log_ns() * 1e-9).tolist(), loads_many(b.payloads(), topic)))
            else:
                continue
            if order:
                names.append(name)
                firsts.append(first)
                offsets.append(b.offsets)
        if order and names:
            if len(names) == 1:
                order_out.extend((names[0], firsts[0] + k) for k in range(offsets[0].size))
            else:
                codes = np.concatenate([np.full(o.size, i) for i, o in enumerate(offsets)])
                index = np.concatenate([np.arange(o.size) + f for o, f in zip(offsets, firsts)])
                by = np.argsort(np.concatenate(offsets), kind="stable")
                order_out.extend(zip(map(names.__getitem__, codes[by].tolist()), index[by].tolist()))
    data.counts = dict(scan.counts)
    return data


def read_log_stock(path: str | Path) -> LogData:
    """:func:`read_log` as it was: the mcap library's ``NonSeekingReader`` and ``json.loads``
    per message. Kept as the reference that tests and ``scripts/bench_readback.py`` compare
    :func:`read_log` with (about 10x slower)."""
    check_readable(path)
    path = Path(path)
    data = LogData(complete=_has_footer(path))
    a2b = binascii.a2b_base64
    frames, order, records = data.frames, data.order, data.records
    for topic, ns, payload, schema in iter_log(path, with_schema=True):
        t = ns * 1e-9
        if topic.startswith("/can/"):
            rec = json.loads(payload)
            data.raw_topic = topic
            raw = a2b(rec["data"]) if _base64_data(schema) else bytes.fromhex(rec["data"])
            order.append(("frame", len(frames)))
            frames.append(RawFrame(t, rec["timestamp"], rec["arbitration_id"], raw,
                                   rec["direction"], bool(rec.get("is_extended_id", False)), ns))
        elif topic.startswith("/rig/"):
            name = topic[5:]
            lst = records.setdefault(name, [])
            order.append((name, len(lst)))
            lst.append((t, json.loads(payload)))
    return data


# -- repair ----------------------------------------------------------------------------------
def repair(src: str | Path, dst: str | Path, compression: str = "zstd") -> dict:
    """Rewrite the log ``src`` (a killed run's, without footer or with a torn last chunk)
    into a complete MCAP ``dst``: every complete record (schemas, channels, messages with
    their times and sequence numbers, metadata), zstd chunks, summary and footer, so that any
    reader (``mcap.reader.make_reader`` with its defaults) opens it. Returns counts."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    src, dst = Path(src), Path(dst)
    f = _open_for_reading(src)
    with f:
        _check_magic(f, src)
    tmp = dst.with_name(dst.name + ".part")
    out = open_log_file(tmp)
    counts = {"messages": 0, "channels": 0, "schemas": 0, "metadata": 0}
    try:
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression={
            "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression])
        writer.start(profile="", library="rig log repair")
        schemas: dict[int, int] = {0: 0}
        channels: dict[int, int] = {}
        with open(src, "rb") as f:
            try:
                for rec in StreamReader(f, record_size_limit=1 << 30).records:
                    if isinstance(rec, Schema):
                        if rec.id in schemas:  # repeated in a summary section
                            continue
                        schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                        counts["schemas"] += 1
                    elif isinstance(rec, Channel):
                        if rec.id in channels:
                            continue
                        channels[rec.id] = writer.register_channel(
                            rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0),
                            metadata=dict(rec.metadata))
                        counts["channels"] += 1
                    elif isinstance(rec, Message):
                        cid = channels.get(rec.channel_id)
                        if cid is None:
                            continue
                        writer.add_message(cid, log_time=rec.log_time, data=rec.data,
                                           publish_time=rec.publish_time, sequence=rec.sequence)
                        counts["messages"] += 1
                    elif isinstance(rec, Metadata):
                        writer.add_metadata(rec.name, dict(rec.metadata))
                        counts["metadata"] += 1
            except Exception:  # EndOfFile, a torn or zero-filled record at the end
                pass
        writer.finish()
        out.close()
        os.replace(tmp, dst)
    except BaseException:
        out.close()
        tmp.unlink(missing_ok=True)
        raise
    return counts
