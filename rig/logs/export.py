"""`rig export`: a run log into the formats the field's tools open.

- ``csv`` and ``mat``: the decoded signals. Every raw frame of the log is decoded through the
  DBC (cantools; physical values converted to SI as rig.wire.codec does: mm -> m), and the table has
  one row per DAQ sample (at each DAQ_ACCEL_BODY frame, the last of a sample; a log without one,
  such as an identification log, at each frame of its most frequent message), one column per
  signal holding the signal's latest value (empty/NaN before its first frame), time from 0 [s]
  in log time (simulated time in lockstep). COUNTER and CRC are left out unless named. A signal
  name carried by two messages (COIL_CURRENT_* is commanded in RIG_DAMPER_CMD and measured in
  DRV_STATUS) is named ``MESSAGE__SIGNAL``. CSV: header ``NAME [unit]``; MAT (scipy.io,
  MATLAB 5): one column vector per signal, ``t``, and a struct ``units``.
- ``mf4``: the raw bus in ASAM MDF 4.10 bus logging, one CAN_DataFrame channel group (ID, IDE,
  DLC, DataLength, DataBytes, Dir, BusChannel 1), the DBC attached, so asammdf's own decoding
  (``MDF.extract_bus_logging``) gives the signals back.
- ``blf`` and ``asc``: the raw bus through python-can's writers (channel 1, rx/tx kept).

Raw formats keep every frame (rx and tx) with its log time (absolute; ASC counts from the
first frame). ``--signals`` (comma separated names or shell patterns such as ``BODY_ACCEL_*``)
selects columns, and for raw formats the frames of messages that carry a selected signal.
"""
from __future__ import annotations

import csv
import fnmatch
import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rig import DBC_PATH
from rig.errors import RigError
from rig.logs.mcaplog import RawFrame, read_log

FORMATS = ("csv", "mat", "mf4", "blf", "asc")
PROTOCOL_SIGNALS = ("COUNTER", "CRC")
ROW_MESSAGE = "DAQ_ACCEL_BODY"


@dataclass
class SignalTable:
    """Decoded signals: ``t`` [s from 0], ``columns[name]`` (same length), ``units[name]``
    (SI, '' when unitless), ``message[name]`` (the DBC message carrying it)."""

    t: list[float]
    columns: dict[str, list[float]]
    units: dict[str, str]
    message: dict[str, str]
    undecodable: int = 0


def _database():
    from rig.wire.codec import load_database

    return load_database(DBC_PATH)


def _si(unit: str) -> tuple[float, str]:
    from rig.wire.codec import UNIT_FACTORS

    if unit not in UNIT_FACTORS:
        raise RigError(f"DBC unit {unit!r} has no SI conversion")
    return UNIT_FACTORS[unit]


def _columns(db) -> tuple[dict[tuple[str, str], str], dict[str, str], dict[str, str]]:
    """(message, signal) -> column name; column -> SI unit; column -> message."""
    count: dict[str, int] = {}
    for msg in db.messages:
        for sig in msg.signals:
            count[sig.name] = count.get(sig.name, 0) + 1
    names, units, owner = {}, {}, {}
    for msg in db.messages:
        for sig in msg.signals:
            col = sig.name if count[sig.name] == 1 else f"{msg.name}__{sig.name}"
            names[(msg.name, sig.name)] = col
            units[col] = _si(sig.unit or "")[1]
            owner[col] = msg.name
    return names, units, owner


def select(available: Sequence[str], patterns: str | None, bare: dict[str, str]) -> list[str]:
    """Columns matching the comma-separated ``patterns`` (a column name, a bare signal name
    or a shell pattern), in DBC order; all but COUNTER/CRC when None. RigError for a pattern
    that matches nothing."""
    if patterns is None:
        return [c for c in available if bare[c] not in PROTOCOL_SIGNALS]
    chosen: set[str] = set()
    for pat in (p.strip() for p in patterns.split(",")):
        if not pat:
            continue
        hit = {c for c in available if fnmatch.fnmatchcase(c, pat) or fnmatch.fnmatchcase(bare[c], pat)}
        if not hit:
            raise RigError(f"--signals: no signal matches {pat!r} (e.g. BODY_ACCEL_FL, TYRE_LOAD_*)")
        chosen |= hit
    return [c for c in available if c in chosen]


def decode_frames(frames: Sequence[RawFrame], signals: str | None = None) -> SignalTable:
    """The decoded-signal table of ``frames`` (see the module doc)."""
    db = _database()
    names, units, owner = _columns(db)
    bare = {col: sig for (_m, sig), col in names.items()}
    by_id = {m.frame_id: m for m in db.messages}
    present = {by_id[f.arbitration_id].name for f in frames if f.arbitration_id in by_id}
    available = [col for (m, _s), col in names.items() if m in present]
    cols = select(available, signals, bare)
    if not cols:
        raise RigError("the log has no frame with a DBC signal to export")
    counts: dict[int, int] = {}
    for f in frames:
        if f.direction == "rx" and f.arbitration_id in by_id:
            counts[f.arbitration_id] = counts.get(f.arbitration_id, 0) + 1
    row_id = db.get_message_by_name(ROW_MESSAGE).frame_id
    if row_id not in counts:
        if not counts:
            raise RigError("the log has no received frame with a DBC message")
        row_id = max(counts, key=counts.__getitem__)
    wanted = set(cols)
    plan: dict[int, list[tuple[str, str, float]]] = {}  # frame id -> (signal, column, factor)
    for msg in db.messages:
        plan[msg.frame_id] = [(s.name, names[(msg.name, s.name)], _si(s.unit or "")[0])
                              for s in msg.signals if names[(msg.name, s.name)] in wanted]
    latest = dict.fromkeys(cols, math.nan)
    out: dict[str, list[float]] = {c: [] for c in cols}
    t: list[float] = []
    bad = 0
    t0 = None
    for f in frames:
        msg = by_id.get(f.arbitration_id)
        if msg is None:
            continue
        steps = plan[f.arbitration_id]
        if steps:
            try:
                values = msg.decode(f.data, decode_choices=False, scaling=True)
            except Exception:  # a frame the DBC cannot decode (length): counted, skipped
                bad += 1
                continue
            for sig, col, factor in steps:
                latest[col] = float(values[sig]) * factor
        if f.arbitration_id == row_id and f.direction == "rx":
            if t0 is None:
                t0 = f.log_ns
            t.append((f.log_ns - t0) * 1e-9)
            for c in cols:
                out[c].append(latest[c])
    return SignalTable(t, out, {c: units[c] for c in cols}, {c: owner[c] for c in cols}, bad)


def _raw_selection(frames: Sequence[RawFrame], signals: str | None) -> list[RawFrame]:
    if signals is None:
        return list(frames)
    db = _database()
    names, _units, owner = _columns(db)
    bare = {col: sig for (_m, sig), col in names.items()}
    cols = select(list(owner), signals, bare)
    ids = {db.get_message_by_name(owner[c]).frame_id for c in cols}
    return [f for f in frames if f.arbitration_id in ids]


def write_csv(table: SignalTable, out: Path) -> None:
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t [s]"] + [f"{c} [{table.units[c] or '1'}]" for c in table.columns])
        cols = list(table.columns.values())
        for i, t in enumerate(table.t):
            w.writerow([repr(t)] + ["" if math.isnan(col[i]) else repr(col[i]) for col in cols])


def write_mat(table: SignalTable, out: Path) -> None:
    import numpy as np
    from scipy.io import savemat

    data: dict[str, Any] = {"t": np.asarray(table.t, dtype=float)}
    for c, col in table.columns.items():
        data[c] = np.asarray(col, dtype=float)
    data["units"] = {"t": "s", **{c: table.units[c] or "1" for c in table.columns}}
    savemat(out, data, oned_as="column", long_field_names=True, do_compression=True)


def _messages(frames: Sequence[RawFrame]):
    import can

    for f in frames:
        yield can.Message(timestamp=f.t, arbitration_id=f.arbitration_id, data=f.data,
                          is_extended_id=f.is_extended_id, is_rx=f.direction == "rx", channel=1,
                          dlc=len(f.data))


def write_python_can(frames: Sequence[RawFrame], out: Path, fmt: str) -> None:
    import can

    writer = can.BLFWriter(str(out)) if fmt == "blf" else can.ASCWriter(str(out))
    try:
        for msg in _messages(frames):
            writer.on_message_received(msg)
    finally:
        writer.stop()


def write_mf4(frames: Sequence[RawFrame], out: Path) -> None:
    """ASAM MDF 4.10 bus logging: one CAN_DataFrame group (as python-can's MF4Writer lays it
    out), written in one append."""
    from hashlib import md5

    import numpy as np
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS
    from can.io.mf4 import STD_DTYPE

    n = len(frames)
    rows = np.zeros(n, dtype=STD_DTYPE)
    rows["CAN_DataFrame.BusChannel"] = 1
    rows["CAN_DataFrame.ID"] = [f.arbitration_id for f in frames]
    rows["CAN_DataFrame.IDE"] = [int(f.is_extended_id) for f in frames]
    sizes = np.array([len(f.data) for f in frames], dtype=np.uint8)
    rows["CAN_DataFrame.DLC"] = sizes
    rows["CAN_DataFrame.DataLength"] = sizes
    rows["CAN_DataFrame.Dir"] = [0 if f.direction == "rx" else 1 for f in frames]
    payload = rows["CAN_DataFrame.DataBytes"]
    for i, f in enumerate(frames):
        payload[i, :len(f.data)] = np.frombuffer(f.data, dtype=np.uint8)
    start_ns = frames[0].log_ns if frames else 0
    stamps = np.array([(f.log_ns - start_ns) * 1e-9 for f in frames], dtype="<f8")
    start = start_ns * 1e-9
    dbc = Path(DBC_PATH).read_bytes()
    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(start, tz=UTC)
    mdf.append(Signal(name="CAN_DataFrame", samples=rows, timestamps=stamps,
                      attachment=(dbc, Path(DBC_PATH).name, md5(dbc).digest()),  # type: ignore[arg-type]
                      source=SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)),
               acq_name="CAN1")
    mdf.save(out, overwrite=True, compression=2)
    mdf.close()


def export(log: str | Path, fmt: str, out: str | Path | None = None,
           signals: str | None = None) -> dict:
    """Write ``log`` as ``fmt`` to ``out`` (default: LOG with the format's suffix); returns
    what was written (path, rows or frames, columns)."""
    if fmt not in FORMATS:
        raise RigError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
    log = Path(log)
    data = read_log(log, topics=(), order=False)  # the raw frames (and the run records)
    if not data.frames:
        raise RigError(f"{log}: no CAN frames in the log")
    out = Path(out) if out is not None else log.with_suffix("." + fmt)
    if out.resolve() == log.resolve():
        raise RigError(f"--out {out} is the log itself")
    if out.exists() and not out.is_file():
        raise RigError(f"--out {out} is not a regular file")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        result: dict = {"log": str(log), "format": fmt, "out": str(out)}
        if fmt in ("csv", "mat"):
            table = decode_frames(data.frames, signals)
            (write_csv if fmt == "csv" else write_mat)(table, out)
            result.update(rows=len(table.t), columns=list(table.columns),
                          undecodable_frames=table.undecodable)
        else:
            frames = _raw_selection(data.frames, signals)
            if fmt == "mf4":
                write_mf4(frames, out)
            else:
                write_python_can(frames, out, fmt)
            result.update(frames=len(frames))
    except OSError as exc:
        raise RigError(f"cannot write {out}: {exc.strerror or exc}") from None
    return result
