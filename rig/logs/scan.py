"""Fast reading of a run log: the MCAP records walked chunk by chunk, messages found through
the chunks' message indexes, and each topic's JSON decoded a chunk at a time.

The mcap library's reader builds a Python object per record and reads it a few bytes at a
time (about 25 us per message on the shared 2-core machine), and ``json.loads`` per record
adds its own per-call overhead: an hour at 500 Hz is ~25 million messages. Here:

- the file is read record by record at the top level (chunks, their message indexes), each
  chunk decompressed in one call (zstd);
- a chunk's message indexes (written after every chunk by the mcap writer) give the offsets of
  each channel's messages in it: a channel that is not wanted is counted (the index's length)
  and never touched. The few records between indexed messages (schemas, channels) are walked.
  A chunk without complete indexes (the last one of a log cut by kill -9), or whose indexes do
  not match its records, is walked record by record instead;
- the messages of a wanted topic in one chunk are decoded with one ``orjson.loads`` of a JSON
  array of them (``json`` when a payload holds what orjson refuses, such as NaN).

Nothing is dropped silently: :attr:`Scan.counts` has the number of messages of every topic,
read or not. A log cut short ends at its last complete record (as :func:`iter_log`).
"""
from __future__ import annotations

import json
import math
import operator
import struct
import sys
from array import array
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from rig.errors import RigError

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 0x03, 0x04, 0x05, 0x06, 0x07
OP_FOOTER, OP_DATA_END = 0x02, 0x0F
_OP_MAX = 0x0F
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc
_MSG_DATA = 9 + _MSG.size  # a message's payload starts this far after its opcode


@dataclass
class Channel:
    """One MCAP channel of a log: topic and the schema data (bytes) of its schema."""

    id: int
    topic: str
    schema: bytes = b""


@dataclass
class Batch:
    """The messages of one channel in one chunk, in write order: ``offsets`` of their records
    in ``buf`` (int64, ascending)."""

    channel: Channel
    buf: bytes
    offsets: np.ndarray

    def __len__(self) -> int:
        return int(self.offsets.size)

    def log_ns(self) -> np.ndarray:
        """Log time [ns] of each message (int64)."""
        return _gather_u64(self.buf, self.offsets + 15).astype(np.int64)

    def payloads(self) -> list[bytes]:
        """The message payloads (bytes)."""
        ends = self.offsets + 9 + _gather_u64(self.buf, self.offsets + 1).astype(np.int64)
        buf = self.buf
        return [buf[a:b] for a, b in zip((self.offsets + _MSG_DATA).tolist(), ends.tolist())]


def _gather_u64(buf: bytes, offsets: np.ndarray) -> np.ndarray:
    """Little-endian u64 at each byte offset of ``buf``."""
    if offsets.size == 0:
        return np.zeros(0, dtype=np.uint64)
    view = np.frombuffer(buf, dtype=np.uint8)
    idx = offsets.astype(np.int64)[:, None] + np.arange(8)
    return np.ascontiguousarray(view[idx]).view("<u8").ravel()


def _string(buf, at: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, at)
    return bytes(buf[at + 4:at + 4 + n]).decode("utf-8", "replace"), at + 4 + n


class Scan:
    """Walks a log's records; :meth:`chunks` yields, per chunk, one :class:`Batch` per channel
    that has messages in it. ``complete`` tells (after the walk) whether the log had a footer
    section (DataEnd or Footer); ``counts`` the messages per topic."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, bytes] = {0: b""}
        self.counts: dict[str, int] = {}
        self.complete = False
        self.walked_chunks = 0
        """chunks read record by record (no usable message index)"""
        self.indexed_chunks = 0
        self.position = 0
        """bytes of the file read so far"""

    # -- records inside a region ------------------------------------------------------------
    def _definition(self, op: int, buf, body: int, end: int) -> None:
        """A schema or channel record (body from ``body`` to ``end``)."""
        try:
            if op == OP_SCHEMA:
                (sid,) = _U16.unpack_from(buf, body)
                _name, at = _string(buf, body + 2)
                _enc, at = _string(buf, at)
                (n,) = _U32.unpack_from(buf, at)
                self.schemas[sid] = bytes(buf[at + 4:at + 4 + n])
            elif op == OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, _ = _string(buf, body + 4)
                if cid not in self.channels:
                    self.channels[cid] = Channel(cid, topic, self.schemas.get(sid, b""))
        except struct.error:
            raise _TornError() from None

    def _walk(self, buf: bytes, start: int, end: int, found: dict[int, list[int]]) -> None:
        """Read the records of ``buf[start:end]``: definitions kept, message offsets added to
        ``found[channel id]``. Stops at the first record that does not fit (a torn end)."""
        at = start
        unpack, msg = _REC.unpack_from, _U16.unpack_from
        while at + 9 <= end:
            op, length = unpack(buf, at)
            body = at + 9
            if body + length > end or op == 0 or op > _OP_MAX:
                raise _TornError()
            if op == OP_MESSAGE:
                if length < _MSG.size:
                    raise _TornError()
                (cid,) = msg(buf, body)
                lst = found.get(cid)
                if lst is None:
                    lst = found[cid] = []
                lst.append(at)
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._definition(op, buf, body, body + length)
            at = body + length

    def _indexed(self, buf: bytes, index: dict[int, np.ndarray]) -> dict[int, np.ndarray] | None:
        """Message offsets per channel from the chunk's message indexes, the records between
        them walked for definitions; None when the indexes do not match the records."""
        if not index:
            return None
        try:
            parts = [v for v in index.values() if v.size]
            if not parts:
                return None
            everything = np.sort(np.concatenate(parts))
            if everything[-1] + _MSG_DATA > len(buf) or everything[0] < 0:
                return None
            view = np.frombuffer(buf, dtype=np.uint8)
            if not np.all(view[everything] == OP_MESSAGE):
                return None
            ends = everything + 9 + _gather_u64(buf, everything + 1).astype(np.int64)
            if np.any(ends[:-1] > everything[1:]) or ends[-1] > len(buf):
                return None
            starts = np.concatenate(([0], ends))
            stops = np.concatenate((everything, [len(buf)]))
            found: dict[int, list[int]] = {}
            for a, b in zip(starts[starts < stops].tolist(), stops[starts < stops].tolist()):
                self._walk(buf, a, b, found)  # schemas and channels
            if found:  # a message the indexes do not name
                return None
            out = {}
            for cid, offs in index.items():
                srt = np.sort(offs)
                if srt.size and not np.all(_U16_at(buf, srt + 9) == cid):
                    return None
                out[cid] = srt
            return out
        except _TornError:
            return None

    def _chunk(self, body: bytes) -> bytes:
        _start, _end, size, _crc = _CHUNK.unpack_from(body, 0)
        comp, at = _string(body, _CHUNK.size)
        (n,) = _U64.unpack_from(body, at)
        data = body[at + 8:at + 8 + n]
        if len(data) < n:
            raise _TornError()
        if comp == "":
            return bytes(data)
        if comp == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if comp == "lz4":
            import lz4.frame  # type: ignore[import-not-found]

            return lz4.frame.decompress(data)
        raise RigError(f"{self.path}: chunk compression {comp!r} is not supported")

    def _batches(self, buf: bytes, index: dict[int, np.ndarray] | None) -> list[Batch]:
        offsets = self._indexed(buf, index) if index is not None else None
        if offsets is None:
            self.walked_chunks += 1
            found: dict[int, list[int]] = {}
            try:
                self._walk(buf, 0, len(buf), found)
            except _TornError:
                pass  # the records before the tear
            offsets = {cid: np.asarray(v, dtype=np.int64) for cid, v in found.items()}
        else:
            self.indexed_chunks += 1
        out = []
        for cid, offs in offsets.items():
            ch = self.channels.get(cid)
            if ch is None or not offs.size:
                continue  # a message before its channel: not readable by any reader
            self.counts[ch.topic] = self.counts.get(ch.topic, 0) + int(offs.size)
            out.append(Batch(ch, buf, offs))
        return out

    # -- the file ---------------------------------------------------------------------------
    def chunks(self) -> Iterator[list[Batch]]:
        """Per chunk (or message outside a chunk), its batches, in write order."""
        if not self.path.exists():
            raise RigError(f"log {self.path} does not exist")
        if not self.path.is_file():
            raise RigError(f"log {self.path} is not a regular file")
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise RigError(f"cannot read log {self.path}: {exc.strerror}") from None
        with f:
            if f.read(8) != MAGIC:
                raise RigError(f"{self.path} is not an MCAP log")
            size = self.path.stat().st_size
            pending: bytes | None = None  # a decompressed chunk waiting for its indexes
            index: dict[int, np.ndarray] = {}
            while True:
                head = f.read(9)
                if len(head) < 9:
                    break
                op, length = _REC.unpack(head)
                if op == 0 or op > _OP_MAX or length > size:
                    break
                body = f.read(length)
                if len(body) < length:
                    break
                self.position = f.tell()
                if op == OP_MESSAGE_INDEX and pending is not None:
                    try:
                        (cid,) = _U16.unpack_from(body, 0)
                        (n,) = _U32.unpack_from(body, 2)
                        entries = np.frombuffer(body, dtype="<u8", count=n // 8, offset=6)
                    except (struct.error, ValueError):
                        break
                    index[cid] = entries[1::2].astype(np.int64)
                    continue
                if pending is not None:  # a complete record after the chunk: its indexes are all there
                    yield self._batches(pending, index)
                    pending, index = None, {}
                if op == OP_CHUNK:
                    try:
                        pending = self._chunk(body)
                    except (_TornError, struct.error):
                        break
                    except RigError:
                        raise
                    except Exception:  # a damaged chunk at the end of a killed log
                        break
                elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):  # outside chunks
                    yield self._batches(head + body, None)
                elif op in (OP_DATA_END, OP_FOOTER):
                    self.complete = True
                    break
            if pending is not None:
                yield self._batches(pending, None)


def _U16_at(buf: bytes, offsets: np.ndarray) -> np.ndarray:
    view = np.frombuffer(buf, dtype=np.uint8)
    o = offsets.astype(np.int64)
    return view[o].astype(np.uint16) | (view[o + 1].astype(np.uint16) << 8)


class _TornError(Exception):
    """A record that runs past its region."""


def has_footer(path: str | Path) -> bool:
    """True when the file ends with the MCAP magic (a complete log)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 16:
            return False
        f.seek(-8, 2)
        return f.read(8) == MAGIC


def loads_many(payloads: list[bytes], what: str = "") -> list[Any]:
    """Decode JSON payloads (one object each) in one call; the stdlib ``json`` where orjson
    refuses (NaN, Infinity, integers past 64 bits). RigError when a payload is not JSON."""
    if not payloads:
        return []
    joined = b"[" + b",".join(payloads) + b"]"
    try:
        out = orjson.loads(joined)
    except orjson.JSONDecodeError:
        try:
            out = json.loads(joined)
        except ValueError:
            out = None
    if not isinstance(out, list) or len(out) != len(payloads):  # one bad payload: find it
        out = []
        for p in payloads:
            try:
                out.append(json.loads(p))
            except ValueError:
                raise RigError(f"a {what or 'log'} record is not JSON: {bytes(p[:60])!r}") from None
    return out


def count_frames(path: str | Path) -> dict[str, int]:
    """Raw frames of a log by direction (``rx``, ``tx``; every ``/can/`` topic), each frame
    decoded, a chunk at a time: constant memory for a log of any length (read_log holds every
    record: about 290 MB per minute of a 500 Hz run)."""
    from rig.logs.mcaplog import check_readable

    check_readable(path)
    out: dict[str, int] = {}
    for batches in Scan(path).chunks():
        for b in batches:
            if b.channel.topic.startswith("/can/"):
                for rec in loads_many(b.payloads(), b.channel.topic):
                    d = rec.get("direction", "") if isinstance(rec, dict) else ""
                    out[d] = out.get(d, 0) + 1
    return out


# -- columns ----------------------------------------------------------------------------------
class RunRecords:
    """The run's configuration and summary out of a log's ``/rig/run`` records (``records``)."""

    records: dict[str, list[tuple[float, dict]]]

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


@dataclass
class LogColumns(RunRecords):
    """Chosen ``/rig/`` topics of a log as numpy columns: ``columns[topic][key]`` (float64,
    NaN where a record lacks the key; object arrays for strings and lists) with ``t`` [s] (log
    time). ``records`` holds the small topics (``run``, ``event``) as (t, dict),
    ``counts`` the messages of every topic (``/can/...`` and ``/rig/...``), read or not."""

    raw_topic: str | None = None
    complete: bool = True
    columns: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    records: dict[str, list[tuple[float, dict]]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def frame_count(self) -> int:
        """Raw frames in the log (every ``/can/`` topic)."""
        return sum(n for t, n in self.counts.items() if t.startswith("/can/"))

    def column(self, topic: str, key: str) -> np.ndarray:
        """``columns[topic][key]``; NaN of the topic's length when absent (empty when no topic)."""
        cols = self.columns.get(topic, {})
        if key in cols:
            return cols[key]
        n = cols["t"].size if "t" in cols else 0
        return np.full(n, np.nan)


def _to_column(values: list) -> np.ndarray:
    """float64 for numbers, bools and None (NaN); an object array for anything else."""
    try:
        arr = np.array(values, dtype=float)
        if arr.ndim == 1:
            return arr
    except (TypeError, ValueError):
        pass
    return _objects(values)


def _objects(values: list) -> np.ndarray:
    """A 1-D object array of ``values`` (lists stay elements, not a second dimension)."""
    return np.fromiter(values, dtype=object, count=len(values))


def _numeric_columns(recs: list[dict], keys: list[str]) -> dict[str, np.ndarray]:
    """The keys whose values (in the first record) are numbers, as float64 columns in one
    numpy call; {} when a record lacks one of them or holds something else there (then each
    key is read on its own)."""
    if not recs:
        return {}
    first = recs[0]
    num = [k for k in keys if isinstance(first.get(k), (int, float))]
    if len(num) < 2:
        return {}
    try:
        mat = np.array(list(map(operator.itemgetter(*num), recs)), dtype=float)
    except (KeyError, TypeError, ValueError):
        return {}
    if mat.shape != (len(recs), len(num)):
        return {}
    return {k: mat[:, i] for i, k in enumerate(num)}


class _ColumnBuilder:
    """Columns grown a chunk at a time: numbers in ``array('d')`` (8 bytes a value, no copy
    when built), anything else in a list (strings interned: the same few names repeat)."""

    def __init__(self, keys: Iterable[str] | None):
        self.keys = None if keys is None else list(keys)
        self.cols: dict[str, array | list] = {}
        self.ns = array("q")
        self.n = 0

    def _append(self, key: str, col: np.ndarray) -> None:
        acc = self.cols[key]
        if col.dtype != object and isinstance(acc, array):
            acc.frombytes(np.ascontiguousarray(col, dtype=np.float64).tobytes())
            return
        if isinstance(acc, array):
            acc = self.cols[key] = acc.tolist()
        acc.extend(sys.intern(v) if type(v) is str else v for v in col.tolist())

    def add(self, ns: np.ndarray, recs: list[dict]) -> None:
        keys = self.keys
        if keys is None:  # the first record's order, then any others
            first = list(recs[0]) if recs else []
            keys = first + sorted(set().union(*recs).difference(first))
        cols = _numeric_columns(recs, keys)
        for k in keys:
            if k not in self.cols:
                self.cols[k] = array("d", [math.nan]) * self.n
            self._append(k, cols[k] if k in cols else _to_column([r.get(k) for r in recs]))
        if len(self.cols) > len(keys):
            wanted = set(keys)
            for k in self.cols:
                if k not in wanted:
                    self._append(k, np.full(len(recs), np.nan))
        self.ns.frombytes(np.ascontiguousarray(ns, dtype=np.int64).tobytes())
        self.n += len(recs)

    def build(self) -> dict[str, np.ndarray]:
        out = {"t": np.frombuffer(self.ns, dtype=np.int64) * 1e-9}
        for k, acc in self.cols.items():
            out[k] = np.frombuffer(acc, dtype=np.float64) if isinstance(acc, array) else _objects(acc)
        return out


def columns_from_records(records: dict[str, list[tuple[float, dict]]], raw_topic: str | None = None,
                         complete: bool = True, frame_count: int = 0) -> LogColumns:
    """:class:`LogColumns` of records already read (rig.logs.mcaplog.LogData.records)."""
    out = LogColumns(raw_topic=raw_topic, complete=complete)
    for name, recs in records.items():
        if name in ("run", "event"):
            out.records[name] = list(recs)
            continue
        b = _ColumnBuilder(None)
        if recs:
            b.add(np.array([round(t * 1e9) for t, _ in recs], dtype=np.int64), [r for _, r in recs])
        out.columns[name] = b.build()
        out.counts[f"/rig/{name}"] = len(recs)
    if raw_topic is not None:
        out.counts[raw_topic] = frame_count
    return out


def read_columns(path: str | Path, topics: Iterable[str],
                 keys: Mapping[str, Iterable[str]] | None = None,
                 progress: Callable[[int], None] | None = None) -> LogColumns:
    """Read the ``/rig/<topic>`` records of ``topics`` into columns (``keys[topic]``: only
    those keys; default every key seen); ``run`` and ``event`` are always read as records.
    Raw frames are counted, not decoded. ``progress`` gets the bytes of the file read so far
    after each chunk."""
    from rig.logs.mcaplog import check_readable

    check_readable(path)
    scan = Scan(path)
    want = [t for t in topics if t not in ("run", "event")]
    builders = {t: _ColumnBuilder(None if keys is None or t not in keys else keys[t]) for t in want}
    out = LogColumns()
    for batches in scan.chunks():
        for b in batches:
            topic = b.channel.topic
            if topic.startswith("/can/"):
                out.raw_topic = topic
                continue
            if not topic.startswith("/rig/"):
                continue
            name = topic[5:]
            if name in ("run", "event"):
                ts = (b.log_ns() * 1e-9).tolist()
                out.records.setdefault(name, []).extend(zip(ts, loads_many(b.payloads(), topic)))
            elif name in builders:
                builders[name].add(b.log_ns(), loads_many(b.payloads(), topic))
        if progress is not None:
            progress(scan.position)
    out.complete = has_footer(path)
    out.counts = dict(scan.counts)
    out.columns = {t: b.build() for t, b in builders.items()}
    return out
