"""RPC III time-history files (MTS RPC drive, response and target files: .rsp, .drv, .tim).

The format, as read and written here:

- The file is a sequence of 512-byte blocks. The header is ``NUM_HEADER_BLOCKS`` blocks of
  four 128-byte records; a record is a keyword (32 bytes) and a value (96 bytes), ASCII,
  NUL-padded. The first three records are, in this order, ``FORMAT`` (``BINARY``),
  ``NUM_HEADER_BLOCKS`` and ``NUM_PARAMS`` (records in use, these three included); the others
  may come in any order. Unused records at the end of the last block are empty (all NUL).
- Keywords used: ``FILE_TYPE`` (TIME_HISTORY), ``TIME_TYPE`` (DRIVE, RESPONSE, ...),
  ``CHANNELS``, ``DELTA_T`` [s], ``PTS_PER_FRAME``, ``PTS_PER_GROUP`` (a multiple of
  PTS_PER_FRAME), ``FRAMES``, ``DATA_TYPE`` (``SHORT_INTEGER``, the default when absent, or
  ``FLOATING_POINT``), ``INT_FULL_SCALE``, and per channel n = 1.. ``DESC.CHAN_n`` (name),
  ``UNITS.CHAN_n``, ``SCALE.CHAN_n`` (engineering value = stored int16 x scale; 1 for float).
- Data start at byte 512 NUM_HEADER_BLOCKS, little-endian int16 or float32, demultiplexed by
  group: group g holds PTS_PER_GROUP points of channel 1, then of channel 2, ... Each channel
  has FRAMES x PTS_PER_FRAME points (whole frames: the tail of a shorter record is padding).
  The last group may be full (padded) or hold only the remaining frames; both are read.

This writer pads the last frame with zeros (a drive rests at 0 there), writes whole groups
(PTS_PER_GROUP = PTS_PER_FRAME) and adds the keyword ``SAMPLES`` (the record's true length,
as the rpc3-file package does); the reader strips the padding when SAMPLES is present.

Every fault in a file raises :class:`Rpc3Error` with one line that names the file and the
record (or the data) at fault. Sizes are checked against the file size before anything is
allocated.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import RigError

BLOCK = 512
RECORD = 128
KEY_LEN = 32
VALUE_LEN = 96
INT_FULL_SCALE = 32752
"""Full-scale int16 count (MTS convention: 2^15 - 16), the largest |count| written."""
DATA_TYPES: dict[str, np.dtype] = {"SHORT_INTEGER": np.dtype("<i2"), "FLOATING_POINT": np.dtype("<f4")}
MAX_CHANNELS = 1024
MAX_HEADER_BLOCKS = 4096
MAX_PTS = 1 << 20
DEFAULT_PTS_PER_FRAME = 1024
EXTENSIONS = (".rsp", ".drv", ".tim", ".rpc", ".rpc3")


class Rpc3Error(RigError, ValueError):
    """A file that is not a readable RPC III time history (the message names the record)."""


def is_rpc3_path(path: str | Path) -> bool:
    """True for a file name with an RPC III extension (.rsp .drv .tim .rpc .rpc3)."""
    return str(path).lower().endswith(EXTENSIONS)


@dataclass
class Rpc3File:
    """A time history: ``data`` (n, channels) in engineering units, sample period ``dt`` [s],
    channel ``names`` (DESC.CHAN_n) and ``units`` (UNITS.CHAN_n), the full ``header`` as read
    (keyword -> string value) and ``padded`` (points of frame padding stripped or present)."""

    dt: float
    data: np.ndarray
    names: list[str]
    units: list[str]
    header: dict[str, str] = field(default_factory=dict)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt

    @property
    def n(self) -> int:
        return int(self.data.shape[0])

    def channel(self, name: str) -> np.ndarray:
        """Column of the channel named ``name`` (exact DESC match)."""
        if name not in self.names:
            raise Rpc3Error(f"no channel {name!r} (channels: {', '.join(self.names)})")
        return self.data[:, self.names.index(name)]


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------

def _record(key: str, value) -> bytes:
    k = key.encode("ascii")
    v = _value_text(value).encode("ascii", "replace")
    if len(k) >= KEY_LEN:
        raise Rpc3Error(f"RPC III keyword {key!r} is longer than {KEY_LEN - 1} characters")
    if len(v) >= VALUE_LEN:
        raise Rpc3Error(f"RPC III value of {key} is longer than {VALUE_LEN - 1} characters")
    return k.ljust(KEY_LEN, b"\0") + v.ljust(VALUE_LEN, b"\0")


def _value_text(value) -> str:
    if isinstance(value, float):
        return repr(value)  # shortest round-trip form
    return str(value)


def write_rpc3(path: str | Path, data: np.ndarray, dt: float, names: Sequence[str],
               units: Sequence[str], *, data_type: str = "FLOATING_POINT", time_type: str = "RESPONSE",
               pts_per_frame: int = DEFAULT_PTS_PER_FRAME, extra: dict | None = None) -> Path:
    """Write ``data`` (n, channels) [engineering units] at period ``dt`` [s] as an RPC III time
    history. SHORT_INTEGER scales each channel so that its peak is INT_FULL_SCALE counts
    (SCALE.CHAN_n = peak / 32752; a zero channel gets scale 1). ``extra`` adds keywords."""
    path = Path(path)
    data = np.asarray(data, dtype=float)
    if data.ndim == 1:
        data = data[:, None]
    n, nch = data.shape
    if data_type not in DATA_TYPES:
        raise Rpc3Error(f"DATA_TYPE {data_type!r} is not one of {', '.join(DATA_TYPES)}")
    if len(names) != nch or len(units) != nch:
        raise Rpc3Error(f"{nch} channels but {len(names)} names and {len(units)} units")
    if n < 1 or not (math.isfinite(dt) and dt > 0):
        raise Rpc3Error(f"need at least one sample and DELTA_T > 0 (got {n} samples, dt {dt})")
    if not np.isfinite(data).all():
        k, c = np.argwhere(~np.isfinite(data))[0]
        raise Rpc3Error(f"channel {names[c]} holds {data[k, c]} at sample {k}")
    frames = -(-n // pts_per_frame)
    total = frames * pts_per_frame
    dtype = DATA_TYPES[data_type]
    scales = np.ones(nch)
    if data_type == "SHORT_INTEGER":
        peak = np.abs(data).max(axis=0)
        scales = np.where(peak > 0, peak / INT_FULL_SCALE, 1.0)
    params: list[tuple[str, object]] = [
        ("FILE_TYPE", "TIME_HISTORY"), ("TIME_TYPE", time_type), ("DATA_TYPE", data_type),
        ("CHANNELS", nch), ("DELTA_T", float(dt)), ("PTS_PER_FRAME", pts_per_frame),
        ("PTS_PER_GROUP", pts_per_frame), ("FRAMES", frames), ("SAMPLES", n),
        ("INT_FULL_SCALE", INT_FULL_SCALE), ("BYPASS_FILTER", 0), ("HALF_FRAMES", 0), ("REPEATS", 1),
        ("OPERATION", "rig"),
    ]
    for i in range(nch):
        params += [(f"DESC.CHAN_{i + 1}", names[i]), (f"UNITS.CHAN_{i + 1}", units[i]),
                   (f"SCALE.CHAN_{i + 1}", float(scales[i])),
                   (f"LOWER_LIMIT.CHAN_{i + 1}", float(data[:, i].min())),
                   (f"UPPER_LIMIT.CHAN_{i + 1}", float(data[:, i].max()))]
    for k, v in (extra or {}).items():
        params.append((k, v))
    num_params = len(params) + 3
    blocks = -(-num_params // (BLOCK // RECORD))
    header = [_record("FORMAT", "BINARY"), _record("NUM_HEADER_BLOCKS", blocks), _record("NUM_PARAMS", num_params)]
    header += [_record(k, v) for k, v in params]
    raw = b"".join(header).ljust(blocks * BLOCK, b"\0")
    padded = np.zeros((total, nch))
    padded[:n] = data
    if data_type == "SHORT_INTEGER":
        counts = np.clip(np.round(padded / scales), -INT_FULL_SCALE, INT_FULL_SCALE).astype(dtype)
    else:
        counts = padded.astype(dtype)
    # (frames, ppf, nch) -> (frames, nch, ppf): each group (= frame here) channel after channel
    body = counts.reshape(frames, pts_per_frame, nch).transpose(0, 2, 1).tobytes()
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(raw + body)
    return path


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------

def _decode(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", "replace").strip()


def read_rpc3(path: str | Path) -> Rpc3File:
    """Read an RPC III time history; Rpc3Error (one line naming the record) on any fault."""
    path = Path(path)
    try:
        size = path.stat().st_size
        fh = path.open("rb")
    except OSError as exc:
        raise Rpc3Error(f"cannot read RPC III file {path}: {exc.strerror or exc}") from None
    with fh:
        return _read(fh, size, str(path))


def _read(fh, size: int, where: str) -> Rpc3File:
    def fail(msg: str) -> None:
        raise Rpc3Error(f"{where}: {msg}")

    if size < BLOCK:
        fail(f"file is {size} bytes, shorter than one {BLOCK}-byte header block")
    first = fh.read(3 * RECORD)
    recs = [(_decode(first[i * RECORD:i * RECORD + KEY_LEN]), _decode(first[i * RECORD + KEY_LEN:(i + 1) * RECORD]))
            for i in range(3)]
    for i, want in enumerate(("FORMAT", "NUM_HEADER_BLOCKS", "NUM_PARAMS")):
        if recs[i][0] != want:
            fail(f"header record {i + 1} is {recs[i][0]!r}, expected {want} (not an RPC III file)")
    if recs[0][1] != "BINARY":
        fail(f"record 1 FORMAT is {recs[0][1]!r}; only BINARY is supported")
    blocks = _int_value(recs[1][1], "NUM_HEADER_BLOCKS", 2, fail, 1, MAX_HEADER_BLOCKS)
    if blocks * BLOCK > size:
        fail(f"record 2 NUM_HEADER_BLOCKS {blocks} needs {blocks * BLOCK} bytes, the file has {size}")
    num_params = _int_value(recs[2][1], "NUM_PARAMS", 3, fail, 3, blocks * (BLOCK // RECORD))
    rest = fh.read(blocks * BLOCK - 3 * RECORD)
    header: dict[str, str] = {}
    record_no: dict[str, int] = {}
    for i in range(num_params):
        if i < 3:
            key, value = recs[i]
        else:
            off = (i - 3) * RECORD
            key, value = _decode(rest[off:off + KEY_LEN]), _decode(rest[off + KEY_LEN:off + RECORD])
        if not key:
            fail(f"header record {i + 1} is empty but NUM_PARAMS says {num_params} records")
        if key in header:
            fail(f"header record {i + 1} repeats keyword {key}")
        header[key] = value
        record_no[key] = i + 1

    def need(key: str) -> str:
        if key not in header:
            fail(f"header has no {key} record")
        return header[key]

    def integer(key: str, lo: int, hi: int) -> int:
        return _int_value(need(key), key, record_no[key], fail, lo, hi)

    def real(key: str) -> float:
        text = need(key)
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            fail(f"record {record_no[key]} {key} is {text!r}, not a finite number")
        return v

    if header.get("FILE_TYPE", "TIME_HISTORY") != "TIME_HISTORY":
        fail(f"record {record_no['FILE_TYPE']} FILE_TYPE is {header['FILE_TYPE']!r}; only TIME_HISTORY is supported")
    data_type = header.get("DATA_TYPE", "SHORT_INTEGER")
    if data_type not in DATA_TYPES:
        fail(f"record {record_no['DATA_TYPE']} DATA_TYPE is {data_type!r}; expected SHORT_INTEGER or FLOATING_POINT")
    dtype = DATA_TYPES[data_type]
    nch = integer("CHANNELS", 1, MAX_CHANNELS)
    dt = real("DELTA_T")
    if dt <= 0:
        fail(f"record {record_no['DELTA_T']} DELTA_T is {header['DELTA_T']!r}, must be > 0 s")
    ppf = integer("PTS_PER_FRAME", 1, MAX_PTS)
    ppg = integer("PTS_PER_GROUP", 1, MAX_PTS)
    if ppg % ppf:
        fail(f"record {record_no['PTS_PER_GROUP']} PTS_PER_GROUP {ppg} is not a multiple of PTS_PER_FRAME {ppf}")
    data_bytes = size - blocks * BLOCK
    frames = integer("FRAMES", 0, 1 << 31)
    fpg = ppg // ppf
    groups = -(-frames // fpg)
    full = groups * ppg * nch * dtype.itemsize
    last_frames = frames - (groups - 1) * fpg if groups else 0
    partial = ((groups - 1) * ppg + last_frames * ppf) * nch * dtype.itemsize if groups else 0
    if data_bytes < partial:
        fail(f"short data: FRAMES {frames} x PTS_PER_FRAME {ppf} x CHANNELS {nch} {data_type} needs "
             f"{partial} bytes after the header, the file has {data_bytes}")
    scales, names, units = [], [], []
    for c in range(1, nch + 1):
        if data_type == "SHORT_INTEGER":
            s = real(f"SCALE.CHAN_{c}")
            if s == 0:
                fail(f"record {record_no[f'SCALE.CHAN_{c}']} SCALE.CHAN_{c} is 0")
            scales.append(s)
        else:
            scales.append(float(header.get(f"SCALE.CHAN_{c}", "1") or 1))
        names.append(header.get(f"DESC.CHAN_{c}", f"CHAN_{c}"))
        units.append(header.get(f"UNITS.CHAN_{c}", ""))
    npts = frames * ppf
    out = np.zeros((npts, nch))
    for g in range(groups):
        pts = ppg if (data_bytes >= full or g < groups - 1) else last_frames * ppf
        chunk = np.frombuffer(fh.read(pts * nch * dtype.itemsize), dtype=dtype)
        if chunk.size != pts * nch:
            fail(f"short data in group {g + 1}")
        block = chunk.reshape(nch, pts).T
        start = g * ppg
        take = min(pts, npts - start)
        out[start:start + take] = block[:take]
    out *= np.asarray(scales)[None, :]
    if not np.isfinite(out).all():
        k, c = np.argwhere(~np.isfinite(out))[0]
        fail(f"data of channel {c + 1} ({names[c]}) holds {out[k, c]} at point {k}")
    if "SAMPLES" in header:
        n = integer("SAMPLES", 0, npts)
        out = out[:n]
    return Rpc3File(dt, out, names, units, header)


def _int_value(text: str, key: str, number: int, fail, lo: int, hi: int) -> int:
    try:
        v = int(text.strip())
    except ValueError:
        try:
            f = float(text)
        except ValueError:
            f = math.nan
        if not (math.isfinite(f) and f == int(f)):
            fail(f"record {number} {key} is {text!r}, not an integer")
        v = int(f)
    if not lo <= v <= hi:
        fail(f"record {number} {key} is {v}, outside {lo}..{hi}")
    return v


# ---------------------------------------------------------------------------------------
# drive files (4 posts) on top of rig.profiles.drive.DriveProfile
# ---------------------------------------------------------------------------------------

_LENGTH = {"m": 1.0, "mm": 1e-3}


def save_drive_rsp(profile, path: str | Path, data_type: str = "FLOATING_POINT") -> Path:
    """Write a DriveProfile as an RPC III DRIVE file: channels FL FR RL RR in metres at the
    profile's rate, sample 0 = the drive's start."""
    from rig import CORNERS

    return write_rpc3(path, profile.x, 1.0 / profile.rate_hz, list(CORNERS), ["m"] * len(CORNERS),
                      data_type=data_type, time_type="DRIVE")


def load_drive_rsp(path: str | Path):
    """A DriveProfile from an RPC III file with the four channels FL FR RL RR (DESC.CHAN_n is
    the corner, or ends in _FL ..; UNITS m or mm). Rpc3Error names what is missing."""
    from rig import CORNERS
    from rig.profiles.drive import DriveProfile

    f = read_rpc3(path)
    cols = []
    for corner in CORNERS:
        hits = [i for i, nm in enumerate(f.names) if nm == corner or nm.upper().endswith("_" + corner)]
        if len(hits) != 1:
            raise Rpc3Error(f"{path}: drive file needs one channel {corner} (DESC.CHAN_n), channels are "
                            f"{', '.join(f.names)}")
        i = hits[0]
        unit = f.units[i].strip().lower()
        if unit not in _LENGTH:
            raise Rpc3Error(f"{path}: record UNITS.CHAN_{i + 1} of {f.names[i]} is {f.units[i]!r}; a drive is in m or mm")
        cols.append(f.data[:, i] * _LENGTH[unit])
    if f.n < 2:
        raise Rpc3Error(f"{path}: drive file has {f.n} samples, needs at least 2")
    meta = {"name": Path(path).stem, "source": str(path), "rate_hz": f.rate_hz, "format": "RPC III",
            "units": "m"}
    return DriveProfile(f.rate_hz, np.column_stack(cols), meta)
