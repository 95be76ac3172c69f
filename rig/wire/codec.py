"""CAN codec: encode and decode rig frames by message name, with E2E protection (rig.wire.protection).

Layouts, IDs, scaling and cycle times come from ``dbc/rig.dbc`` through cantools; nothing
about a frame is written in code. Values in and out are SI (m, m/s, m/s^2, N, A): the codec
converts at the boundary by the unit string of each signal in the DBC (``"mm"`` and
``"mm/s"`` are 1e-3 of m and m/s; the others are SI already).

Hot path. cantools' compiled bit layouts (``Message._codecs['formats']``, bitstruct) pack and
unpack the payload; the scaling, clipping and unit conversion of every signal are generated
once per message as plain code with the DBC's constants (``_encode_function``,
``_decode_function``), so a frame costs one pack/unpack, one CRC-8 over <= 9 bytes and a few
multiplications. ``encoder(name, signals)`` takes the values as a sequence in a fixed signal
order (a sender's per-cycle frames, no dict); ``encode`` is that encoder for the dict's keys;
``group_encoder`` builds several frames from one flat sequence in one call. ``encode`` clips
to the signal's DBC range (never wraps, never raises on a finite value); ``encode_strict``/``validate`` refuse out-of-range values with an error naming
the signal. A test cross-checks both paths against ``cantools.Message.encode``/``decode``.

Receive checks (``decode``), in order, each counted in ``Codec.drops`` when it fails:
``error_frame``, ``remote_frame``, ``extended_id`` (a 29-bit frame, also one whose ID holds
a rig frame's 11 bits), ``unknown_id``, ``wrong_length``, ``bad_crc``, ``bad_enum`` (an enum
value the DBC's VAL_ table does not name: MODE 5-7, STATE 5-7; checked before the counter,
so it leaves the counter reference alone), ``stale`` (``now - msg.timestamp`` beyond the
message's max age, default 10 cycle times; only when ``now`` is given), ``counter_repeat``,
``counter_skip``. Counters are tracked per frame ID. Every accepted frame's physical signal
that sits at an end of its DBC range is counted per signal in ``Codec.saturated`` (the
sender clipped it: the true value may lie beyond). After a skip the skipped-to frame is
dropped and becomes the new reference, so the next in-order frame is accepted (resync). A
stale frame still moves the reference (it is authentic, only late).

Second sender: counter faults that a lost frame does not explain (a repeat, or a skip with
no CRC/length drop of that ID before it), INTEGRITY_RESYNCS of them on one ID within
INTEGRITY_WINDOW_S, count in ``Codec.integrity_faults`` and call ``Codec.on_integrity``
(the loop goes SAFE on it). The E2E layer cannot tell a forged frame from a real one
(docs/safety.md); this only notices two senders of one frame interleaving.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import cache, lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import can
import cantools

from rig import CORNERS, DBC_PATH
from rig.errors import CodecError
from rig.wire.protection import (
    COUNTER_BITS,
    COUNTER_MASK,
    CRC8_TABLE,
    XOR_OUT,
    crc_byte_index,
    data_id_register,
)

COUNTER_SIGNAL = "COUNTER"
CRC_SIGNAL = "CRC"
DROP_REASONS = ("bad_crc", "counter_skip", "counter_repeat", "wrong_length", "unknown_id", "stale",
                "remote_frame", "error_frame", "extended_id", "bad_enum")
DEFAULT_STALE_CYCLES = 10.0
INTEGRITY_RESYNCS = 3
"""Unexplained counter faults of one message within INTEGRITY_WINDOW_S that make a
bus-integrity fault (`Codec._resync`)."""
INTEGRITY_WINDOW_S = 1.0
_MAX_DROP_KEYS = 256
_MAX_ENCODERS = 1024  # cached `Codec.encoder`s (one per message and signal order in use)
_new_object = object.__new__
# `encode` builds its can.Message without __init__ only while python-can's Message has exactly
# these slots (python-can 4.x); otherwise through the constructor.
_FAST_MESSAGE = set(getattr(can.Message, "__slots__", ())) == {
    "__weakref__", "arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
    "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp",
}

UNIT_FACTORS: dict[str, tuple[float, str]] = {
    "": (1.0, ""),
    "mm": (1e-3, "m"),
    "mm/s": (1e-3, "m/s"),
    "m": (1.0, "m"),
    "m/s": (1.0, "m/s"),
    "m/s^2": (1.0, "m/s^2"),
    "N": (1.0, "N"),
    "A": (1.0, "A"),
    "mA": (1e-3, "A"),
    "s": (1.0, "s"),
    "ms": (1e-3, "s"),
}
"""DBC unit string -> (factor to SI, SI unit). A unit not listed here is refused at load."""


class Frame(NamedTuple):
    """One accepted frame. ``values`` holds every signal of the message, physical signals as
    SI floats, unitless ones (COUNTER, CRC, enums, flags) as ints."""

    name: str
    values: dict[str, float]
    counter: int
    timestamp: float
    arbitration_id: int


Encoder = Callable[..., can.Message]
"""``enc(values, counter=None) -> can.Message`` (`Codec.encoder`)."""
GroupEncoder = Callable[..., list[can.Message]]
"""``enc(values, counter=None) -> list[can.Message]`` (`Codec.group_encoder`)."""


@cache
def corner_signals(prefix: str) -> tuple[str, str, str, str]:
    """Signal names of a per-corner quantity: ``prefix_FL, prefix_FR, prefix_RL, prefix_RR``."""
    return tuple(f"{prefix}_{corner}" for corner in CORNERS)  # type: ignore[return-value]


def corner_values(values: Mapping[str, float], prefix: str) -> tuple[float, float, float, float]:
    """The four corner values (FL, FR, RL, RR) of ``prefix`` from a frame's values."""
    fl, fr, rl, rr = corner_signals(prefix)
    return values[fl], values[fr], values[rl], values[rr]


def corner_dict(prefix: str, corner_vals: Sequence[float]) -> dict[str, float]:
    """``{prefix_FL: v0, ...}`` from four values in corner order, for ``Codec.encode``."""
    if len(corner_vals) != len(CORNERS):
        raise CodecError(f"{prefix}: need {len(CORNERS)} corner values, got {len(corner_vals)}")
    return dict(zip(corner_signals(prefix), (float(v) for v in corner_vals)))


@lru_cache(maxsize=8)
def _load_database(path: str, mtime_ns: int) -> cantools.database.can.Database:
    try:
        db = cantools.database.load_file(path, strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CodecError(f"cannot load DBC {path}: {first}") from None
    if not isinstance(db, cantools.database.can.Database):
        raise CodecError(f"cannot load DBC {path}: not a CAN database")
    return db


def load_database(dbc_path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    """The cantools database of ``dbc_path``, parsed once per process (and again if the file
    changes). Raises CodecError with a one-line reason."""
    path = Path(dbc_path)
    try:
        mtime = path.stat().st_mtime_ns
    except OSError as exc:
        raise CodecError(f"cannot load DBC {path}: {exc.strerror}") from None
    return _load_database(str(path.resolve()), mtime)


# cantools versions whose private ``Message._codecs["formats"]`` (bitstruct formats with
# ``big_endian``/``little_endian`` attributes) the fast path was checked on; pyproject.toml
# pins the same range, and tests/test_codec_cantools_api.py fails with this message first.
CANTOOLS_CHECKED = "45"


def compiled_formats(message: cantools.database.can.Message):
    """cantools' compiled bit layouts of ``message`` (a private API; see CANTOOLS_CHECKED)."""
    try:
        formats = message._codecs["formats"]  # type: ignore[index]  # None: the TypeError below
        formats.big_endian.pack, formats.little_endian.pack  # noqa: B018 (the shape used)
    except (AttributeError, KeyError, TypeError) as exc:
        raise CodecError(
            f"cantools {cantools.__version__} changed Message._codecs (the codec's fast path was "
            f"checked on cantools {CANTOOLS_CHECKED}.x): install cantools {CANTOOLS_CHECKED}.x "
            f"or update rig/wire/codec.py ({type(exc).__name__}: {exc})") from None
    return formats


class _Spec:
    """Everything the hot path needs about one message, precomputed at load."""

    __slots__ = (
        "be_fmt", "choices", "crc_index", "crc_init", "cycle_time", "dec_scaled", "decode", "enc",
        "enum_ok", "frame_id", "is_fd", "le_fmt", "length", "max_age", "message", "name", "names",
        "ranges_si", "sat_bounds", "si_units",
    )
    name: str
    frame_id: int
    length: int
    message: cantools.database.can.Message
    is_fd: bool
    crc_index: int                       # byte of the CRC
    crc_init: int                        # CRC-8 register after the data ID
    be_fmt: Any                          # cantools' compiled (bitstruct) layouts, None if unused
    le_fmt: Any
    dec_scaled: tuple[tuple[str, float, float], ...]  # (signal, divisor, SI offset) of physical signals
    enc: tuple[tuple[str, float, float, float, int, int], ...]  # (signal, 1/factor, offset, scale, lo, hi)
    choices: dict[str, dict[str, int]]   # signal -> choice name -> raw
    names: frozenset[str]
    cycle_time: float                    # [s], 0 if the DBC gives none
    max_age: float                       # [s]
    si_units: dict[str, str]
    ranges_si: dict[str, tuple[float, float]]
    sat_bounds: dict[str, tuple[int | None, int]]  # raw range ends counted as saturation (None: a floor)
    enum_ok: tuple[tuple[str, frozenset[int]], ...]  # enum signal -> the raw values the DBC names
    decode: Callable[[can.Message, bytes | bytearray, float | None], Frame | None]


def _raw_bounds(signal) -> tuple[int, int]:
    """Raw integer range of ``signal``: its bit range intersected with its DBC [min|max]."""
    n = signal.length
    lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signal.is_signed else (0, (1 << n) - 1)
    conv = signal.conversion
    smin, smax = signal.minimum, signal.maximum
    if smin is None or smax is None or (smin == 0 and smax == 0):
        return lo, hi
    a, b = (smin - conv.offset) / conv.scale, (smax - conv.offset) / conv.scale
    a, b = min(a, b), max(a, b)
    return max(lo, math.ceil(a - 1e-6)), min(hi, math.floor(b + 1e-6))


_CRC_UNROLL = 16  # longest frame whose generated CRC is unrolled [bytes]


def _crc_lines(spec: _Spec) -> list[str]:
    """Generated lines leaving in ``c`` the E2E CRC-8 register (rig.wire.protection, before XOR_OUT) over
    the data ID and every payload byte of ``data`` but the CRC byte. Classic frames (up to
    `_CRC_UNROLL` bytes) get it as one nested table lookup over the unpacked bytes ``b0``...
    (no loop, no slice: 0.2 us less per frame here), longer ones as a loop."""
    i, n = spec.crc_index, spec.length
    if n > _CRC_UNROLL:
        lines = [f"    c = {spec.crc_init}"]
        if i > 0:
            lines += [f"    for b in data[:{i}]:", "        c = T[c ^ b]"]
        if i + 1 < n:
            lines += [f"    for b in data[{i + 1}:]:", "        c = T[c ^ b]"]
        return lines
    expr = str(spec.crc_init)
    for k in range(n):
        if k != i:
            expr = f"T[{expr} ^ b{k}]"
    return [f"    {', '.join(f'b{k}' for k in range(n))}, = data", f"    c = {expr}"]


def _raw_lines(spec: _Spec, args: dict[str, str], tag: str) -> tuple[list[str], str]:
    """Generated lines (indented for a ``try:``) computing the raw integers of `spec`'s
    signals from the value variables ``args[signal]`` (signals not in `args` are 0): per
    signal ``x = (v / unit factor - offset) / scale``, clipped to its raw range, rounded
    (round(NaN) raises ValueError). Returns the lines and the expression of the raw dict
    (COUNTER and CRC 0). `tag` keeps the names of several frames apart."""
    lines, items = [], []
    for j, (sig, inv_factor, offset, scale, lo, hi) in enumerate(spec.enc):
        if sig in args:
            x = args[sig] if inv_factor == 1.0 else f"{args[sig]} * {inv_factor!r}"  # exact: v * 1.0 == v
            if offset != 0.0:  # v - 0.0 == v, -0.0 included
                x = f"({x} - {offset!r})"
            lines.append(f"        x = {x} / {scale!r}")
            lines.append(f"        r{tag}_{j} = {lo} if x < {lo} else {hi} if x > {hi} else round(x)")
            items.append(f"{sig!r}: r{tag}_{j}")
        else:  # not given: the raw value of 0.0
            x0 = (0.0 * inv_factor - offset) / scale
            items.append(f"{sig!r}: {lo if x0 < lo else hi if x0 > hi else round(x0)}")
    return lines, "{" + ", ".join(items + [f"{COUNTER_SIGNAL!r}: 0", f"{CRC_SIGNAL!r}: 0"]) + "}"


def _frame_lines(spec: _Spec, raw: str, tag: str, out: str) -> list[str]:
    """Generated lines that finish frame `spec` from its raw dict ``raw`` into the
    can.Message ``out``: COUNTER (``counter`` mod 16 when given, else the message's rolling
    counter in ``tx_next``, which continues after it either way), cantools' compiled layouts
    (bitstruct) pack, then the CRC byte, the E2E CRC-8 (rig.wire.protection) of the data ID and every
    other payload byte; the Message built without ``__init__`` where ``_FAST_MESSAGE``
    allows. Names the frame's pack functions ``be{tag}``/``le{tag}``."""
    L = ["    if counter is None:",
         f"        k = tx_next[{spec.name!r}]",
         "    else:",
         f"        k = counter & {COUNTER_MASK}",
         f"    tx_next[{spec.name!r}] = (k + 1) & {COUNTER_MASK}",
         f"    {raw}[{COUNTER_SIGNAL!r}] = k"]
    be, le = f"be{tag}", f"le{tag}"
    if spec.be_fmt is None:
        L.append(f"    data = bytearray({le}({raw})[::-1])")
    elif spec.le_fmt is None:
        L.append(f"    data = bytearray({be}({raw}))")
    else:
        L.append(f"    data = bytearray((int.from_bytes({be}({raw}), 'big') | int.from_bytes({le}({raw}), 'little'))"
                 f".to_bytes({spec.length}, 'big'))")
    L += _crc_lines(spec)
    L.append(f"    data[{spec.crc_index}] = c ^ {XOR_OUT}")
    if _FAST_MESSAGE:  # what can.Message(...) builds, without its ~0.7 us of argument checks
        L += [f"    {out} = m = new(Message)", "    m.timestamp = 0.0", f"    m.arbitration_id = {spec.frame_id}",
              "    m.is_extended_id = False", "    m.is_remote_frame = False", "    m.is_error_frame = False",
              "    m.channel = None", f"    m.dlc = {spec.length}", "    m.data = data", f"    m.is_fd = {spec.is_fd}",
              "    m.is_rx = True", "    m.bitrate_switch = False", "    m.error_state_indicator = False"]
    else:
        L.append(f"    {out} = Message(arbitration_id={spec.frame_id}, data=data, is_extended_id=False, "
                 f"is_fd={spec.is_fd}, dlc={spec.length})")
    return L


def _pack_names(spec: _Spec, tag: str) -> dict:
    return {f"be{tag}": spec.be_fmt.pack if spec.be_fmt else None, f"le{tag}": spec.le_fmt.pack if spec.le_fmt else None}


def _value_args(signals: Sequence[str], first: int = 0) -> tuple[list[str], dict[str, str]]:
    """Unpacking targets for values given in the order of `signals` (COUNTER and CRC are
    ignored: ``_``), and signal -> variable name."""
    targets, args = [], {}
    for k, sig in enumerate(signals):
        if sig in (COUNTER_SIGNAL, CRC_SIGNAL):
            targets.append("_")
        else:
            targets.append(f"a{first + k}")
            args[sig] = f"a{first + k}"
    return targets, args


def _encode_function(spec: _Spec, signals: tuple[str, ...], tx_next: dict, slow_raw):
    """Generated ``enc(values, counter=None) -> can.Message`` for ``spec``, the values given in
    the order of ``signals`` (others 0), as plain code with the DBC's constants baked in
    (`_raw_lines`, `_frame_lines`). A choice name, NaN or a wrong number of values go to
    ``slow_raw(values)``, which maps choice names or raises CodecError naming the signal."""
    targets, args = _value_args(signals)
    L = ["def enc(v, counter=None):", "    try:"]
    L.append(f"        {', '.join(targets)}, = v" if targets else "        () = v")
    lines, raw = _raw_lines(spec, args, "")
    L += lines
    L += [f"        raw = {raw}", "    except (TypeError, ValueError):", "        raw = slow_raw(v)"]
    L += _frame_lines(spec, "raw", "", "m")
    L.append("    return m")
    ns: dict = {"tx_next": tx_next, "slow_raw": slow_raw, "T": CRC8_TABLE, "new": _new_object,
                "Message": can.Message, **_pack_names(spec, "")}
    exec("\n".join(L), ns)
    return ns["enc"]


def _group_encode_function(specs: Sequence[_Spec], signals: Sequence[Sequence[str]], tx_next: dict,
                           single: Sequence):
    """Generated ``enc(values, counter=None) -> list[can.Message]``: the frames of `specs`,
    each as its `_encode_function` would build it, from one flat sequence of values (each
    frame's in the order of its `signals`, frame after frame), all with the same counter
    when given. One call instead of one per frame, and no slicing. When a value needs the
    slow path (choice name, NaN, wrong count), the frames are built by their own encoders
    ``single[k]`` instead (which raise CodecError naming the signal), after a check of the
    number of values."""
    bounds, first = [], 0
    for sigs in signals:
        bounds.append((first, first + len(sigs)))
        first += len(sigs)
    targets, lines = [], []
    for k, (spec, sigs) in enumerate(zip(specs, signals)):
        t, args = _value_args(sigs, bounds[k][0])
        targets += t
        body, raw = _raw_lines(spec, args, str(k))
        lines += body + [f"        raw{k} = {raw}"]
    names = "+".join(spec.name for spec in specs)

    def slow(v, counter):
        if len(v) != first:
            raise CodecError(f"{names}: {len(v)} values for {first} signals")
        return [enc(v[a:b], counter) for enc, (a, b) in zip(single, bounds)]

    L = ["def enc(v, counter=None):", "    try:", f"        {', '.join(targets)}, = v" if targets else "        () = v"]
    L += lines
    L += ["    except (TypeError, ValueError):", "        return slow(v, counter)"]
    ns: dict = {"tx_next": tx_next, "slow": slow, "T": CRC8_TABLE, "new": _new_object, "Message": can.Message}
    for k, spec in enumerate(specs):
        L += _frame_lines(spec, f"raw{k}", str(k), f"m{k}")
        ns.update(_pack_names(spec, str(k)))
    L.append(f"    return [{', '.join(f'm{k}' for k in range(len(specs)))}]")
    exec("\n".join(L), ns)
    return ns["enc"]


def _decode_function(spec: _Spec, codec: Codec):
    """Generated ``dec(msg, data, now) -> Frame | None``: the checks of ``Codec.decode`` after
    the ID lookup, for ``spec``, as plain code with the DBC's constants baked in (length, E2E
    CRC-8 of the data ID and every other byte, then the counter and stale checks on the raw
    values that cantools' compiled layouts unpack); each physical signal becomes SI,
    ``raw / divisor + offset``, unitless ones stay raw ints."""
    L = ["def dec(msg, data, now):",
         f"    if len(data) != {spec.length}:",
         f"        lost[{spec.frame_id}] = True",
         f"        return drop('wrong_length', {spec.name!r})"]
    L += _crc_lines(spec)
    L += [f"    if c ^ {XOR_OUT} != data[{spec.crc_index}]:", f"        lost[{spec.frame_id}] = True",
          f"        return drop('bad_crc', {spec.name!r})"]
    if spec.be_fmt is None:
        L.append("    d = le(data[::-1])")
    elif spec.le_fmt is None:
        L.append("    d = be(data)")
    else:
        L.append("    d = {**be(data), **le(data[::-1])}")
    for sig, allowed in spec.enum_ok:
        L += [f"    if d[{sig!r}] not in {allowed!r}:", f"        return drop('bad_enum', {spec.name!r})"]
    L += [f"    counter = d[{COUNTER_SIGNAL!r}]",
          f"    last = rx_last.get({spec.frame_id})",
          f"    rx_last[{spec.frame_id}] = counter",
          "    timestamp = msg.timestamp",
          "    if now is not None and now - timestamp > spec.max_age:",
          f"        return drop('stale', {spec.name!r})",
          "    if last is not None:",
          f"        delta = (counter - last) & {COUNTER_MASK}",
          "        if delta == 0:",
          f"            return resync('counter_repeat', {spec.name!r}, {spec.frame_id}, timestamp)",
          "        if delta > codec.max_counter_delta:",
          f"            return resync('counter_skip', {spec.name!r}, {spec.frame_id}, timestamp)"]
    for sig, divisor, off in spec.dec_scaled:
        # raw is an int, so raw / divisor is -0.0 only for raw 0 and a negative divisor: there
        # the "+ 0.0" makes it 0.0 (as cantools gives); elsewhere it changes nothing
        keep = off != 0.0 or divisor < 0
        lo, hi = spec.sat_bounds[sig]
        test = f"r >= {hi}" if lo is None else f"r >= {hi} or r <= {lo}"
        L += [f"    r = d[{sig!r}]", f"    if {test}:", f"        sat[{sig!r}] += 1"]
        L.append(f"    d[{sig!r}] = r / {divisor!r}" + (f" + {off!r}" if keep else ""))
    L.append(f"    return Frame({spec.name!r}, d, counter, timestamp, {spec.frame_id})")
    ns: dict = {"drop": codec._drop, "T": CRC8_TABLE, "rx_last": codec._rx_last, "spec": spec, "codec": codec,
                "sat": codec._saturated, "resync": codec._resync, "lost": codec._lost,
                "Frame": Frame, "be": spec.be_fmt.unpack if spec.be_fmt else None,
                "le": spec.le_fmt.unpack if spec.le_fmt else None}
    exec("\n".join(L), ns)
    return ns["dec"]


class Codec:
    """Encode/decode rig frames by message name, with counter and CRC (see module doc).

    Parameters
    ----------
    dbc_path : path of the DBC (default ``rig.DBC_PATH``).
    max_age : stale limit in s, for every message (float) or per message name (mapping);
        messages not named get ``stale_cycles`` times their GenMsgCycleTime.
    stale_cycles : default max age in cycle times (10, as opendbc's parser).
    max_counter_delta : largest accepted counter step (1 = only consecutive frames).
    """

    def __init__(
        self,
        dbc_path: str | Path = DBC_PATH,
        max_age: float | Mapping[str, float] | None = None,
        stale_cycles: float = DEFAULT_STALE_CYCLES,
        max_counter_delta: int = 1,
    ) -> None:
        self.db = load_database(dbc_path)
        self.dbc_path = Path(dbc_path)
        if not 1 <= max_counter_delta <= 14:
            raise CodecError(f"max_counter_delta must be in 1..14, got {max_counter_delta}")
        self.max_counter_delta = max_counter_delta
        self._by_name: dict[str, _Spec] = {}
        self._by_id: dict[int, _Spec] = {}
        for message in self.db.messages:
            spec = self._build_spec(message, stale_cycles)
            self._by_name[spec.name] = spec
            self._by_id[spec.frame_id] = spec
        if isinstance(max_age, Mapping):
            for name, age in max_age.items():
                self._spec(name).max_age = float(age)
        elif max_age is not None:
            for spec in self._by_name.values():
                spec.max_age = float(max_age)
        self._tx_next: dict[str, int] = dict.fromkeys(self._by_name, 0)
        # (name, signals) -> encoder, ("group", ((name, signals), ...)) -> group encoder
        self._encoders: dict[tuple, Callable[..., Any]] = {}
        self._rx_last: dict[int, int] = {}
        self._saturated: dict[str, int] = {}
        self._lost: dict[int, bool] = {}
        self._resyncs: dict[int, deque] = {}
        self.integrity_faults: dict[str, int] = {}
        """Second-sender detections per message (see `on_integrity`)."""
        self.on_integrity: Callable[[str, str], None] | None = None
        """Called as ``on_integrity(message, detail)`` when a message's counter looks like two
        senders (INTEGRITY_RESYNCS unexplained counter faults within INTEGRITY_WINDOW_S)."""
        for spec in self._by_name.values():
            for sig in spec.sat_bounds:
                self._saturated[sig] = 0
        for spec in self._by_name.values():
            spec.decode = _decode_function(spec, self)
        self.drops: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self.drops_by_message: dict[str, dict[str, int]] = {}

    # ------------------------------------------------------------------ load
    def _build_spec(self, message, stale_cycles: float) -> _Spec:
        name = message.name
        if message.is_container or message.is_multiplexed():
            raise CodecError(f"{name}: multiplexed and container messages are not supported")
        signals = {s.name: s for s in message.signals}
        for required in (COUNTER_SIGNAL, CRC_SIGNAL):
            if required not in signals:
                raise CodecError(f"{name}: every rig frame needs a {required} signal")
        counter = signals[COUNTER_SIGNAL]
        if counter.length != COUNTER_BITS or counter.is_signed or counter.conversion.scale != 1:
            raise CodecError(f"{name}.{COUNTER_SIGNAL}: must be a {COUNTER_BITS}-bit unsigned unscaled signal "
                             "(rig.wire.protection.COUNTER_BITS)")
        spec = _Spec()
        spec.name, spec.frame_id, spec.length = name, message.frame_id, message.length
        spec.message, spec.is_fd = message, bool(message.is_fd)
        if message.is_extended_frame or message.frame_id > 0x7FF:
            raise CodecError(f"{name}: only 11-bit frame IDs are used on the rig bus")
        spec.crc_index = crc_byte_index(signals[CRC_SIGNAL], message.length, name)
        spec.crc_init = data_id_register(message.frame_id)
        formats = compiled_formats(message)
        has_be = any(s.byte_order == "big_endian" for s in message.signals)
        has_le = any(s.byte_order == "little_endian" for s in message.signals)
        spec.be_fmt = formats.big_endian if has_be else None
        spec.le_fmt = formats.little_endian if has_le else None
        dec_scaled: list[tuple[str, float, float]] = []
        enc: list[tuple[str, float, float, float, int, int]] = []
        choices: dict[str, dict[str, int]] = {}
        si_units: dict[str, str] = {}
        ranges: dict[str, tuple[float, float]] = {}
        sat_bounds: dict[str, tuple[int | None, int]] = {}
        for s in message.signals:
            conv = s.conversion
            if conv.is_float:
                raise CodecError(f"{name}.{s.name}: float signals are not supported")
            unit = s.unit or ""
            if unit not in UNIT_FACTORS:
                raise CodecError(f"{name}.{s.name}: unit {unit!r} has no SI conversion")
            factor, si_unit = UNIT_FACTORS[unit]
            si_units[s.name] = si_unit
            lo, hi = _raw_bounds(s)
            k, off = conv.scale * factor, conv.offset * factor
            lo_si, hi_si = sorted((lo * k + off, hi * k + off))
            ranges[s.name] = (lo_si, hi_si)
            if unit:  # physical signal: SI float on decode, value = raw / divisor + offset
                inv = 1.0 / k  # dividing by an exact integer (1000, 20000) rounds like the decimal
                divisor = float(round(inv)) if abs(inv - round(inv)) < 1e-9 * abs(inv) else inv
                dec_scaled.append((s.name, divisor, float(off)))
                # saturation: the raw range ends; a lower end of 0 on an unsigned signal is
                # a physical floor (0 A), not a clipped value
                floor = not s.is_signed and lo == 0
                sat_bounds[s.name] = (None if floor else lo, hi)
            elif conv.scale != 1 or conv.offset != 0:
                raise CodecError(f"{name}.{s.name}: a scaled signal needs a unit")
            if conv.choices:
                choices[s.name] = {str(v): int(raw) for raw, v in conv.choices.items()}
            if s.name not in (COUNTER_SIGNAL, CRC_SIGNAL):
                # raw = (v_si / factor - offset) / scale, clipped to [lo, hi], rounded
                enc.append((s.name, 1.0 / factor, float(conv.offset), float(conv.scale), lo, hi))
        spec.dec_scaled, spec.enc, spec.choices = tuple(dec_scaled), tuple(enc), choices
        # enums: a raw value the DBC's VAL_ table does not name is refused (bad_enum)
        spec.enum_ok = tuple((sig, frozenset(table.values())) for sig, table in choices.items())
        spec.si_units, spec.ranges_si, spec.sat_bounds = si_units, ranges, sat_bounds
        spec.names = frozenset(signals)
        spec.cycle_time = (message.cycle_time or 0) * 1e-3
        spec.max_age = stale_cycles * spec.cycle_time if spec.cycle_time > 0 else math.inf
        return spec

    def _spec(self, name: str) -> _Spec:
        try:
            return self._by_name[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {self.dbc_path.name}") from None

    # ------------------------------------------------------------------ info
    @property
    def names(self) -> list[str]:
        """Message names in DBC order."""
        return list(self._by_name)

    def message(self, name: str):
        """The cantools ``Message`` of ``name`` (length, frame_id, cycle_time in ms, signals)."""
        return self._spec(name).message

    def frame_id(self, name: str) -> int:
        return self._spec(name).frame_id

    def name_of(self, frame_id: int) -> str | None:
        """Message name of an arbitration ID, or None when the DBC has no such frame."""
        spec = self._by_id.get(frame_id)
        return spec.name if spec else None

    def cycle_time(self, name: str) -> float:
        """GenMsgCycleTime of ``name`` in s (0.0 when the DBC gives none)."""
        return self._spec(name).cycle_time

    def max_age(self, name: str) -> float:
        """Stale limit of ``name`` in s."""
        return self._spec(name).max_age

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """Encodable range of a signal in SI (DBC [min|max] within its bit range)."""
        spec = self._spec(name)
        if signal not in spec.ranges_si:
            raise CodecError(f"no signal {signal!r} in message {name}")
        return spec.ranges_si[signal]

    def si_unit(self, name: str, signal: str) -> str:
        spec = self._spec(name)
        if signal not in spec.si_units:
            raise CodecError(f"no signal {signal!r} in message {name}")
        return spec.si_units[signal]

    def choice_value(self, name: str, signal: str, choice: str) -> int:
        """Raw value of an enum choice name (``choice_value('RIG_HEARTBEAT', 'MODE', 'RUN')``)."""
        table = self._spec(name).choices.get(signal)
        if not table or choice not in table:
            known = ", ".join(table) if table else "none"
            raise CodecError(f"{name}.{signal}: no choice {choice!r} (choices: {known})")
        return table[choice]

    def choice_name(self, name: str, signal: str, value: int) -> str:
        """Choice name of a raw enum value (``str(value)`` when the DBC names none)."""
        table = self._spec(name).choices.get(signal, {})
        for choice, raw in table.items():
            if raw == value:
                return choice
        return str(value)

    # ------------------------------------------------------------------ encode
    def encode(self, name: str, values: Mapping[str, float | str], counter: int | None = None) -> can.Message:
        """Frame ``name`` from SI ``values`` (missing signals 0), with COUNTER and CRC filled.

        COUNTER is ``counter`` mod 16 (rig.wire.protection) when given (e.g. the DAQ sample counter), else this codec's
        own rolling counter of the message; either way the rolling counter continues after it.
        Values are clipped to the DBC range; NaN, an unknown signal or an unknown choice raise
        CodecError. The same as ``encoder(name, tuple(values))(values.values(), counter)``.
        """
        enc = self._encoders.get((name, tuple(values)))
        if enc is None:
            enc = self.encoder(name, tuple(values))
        return enc(values.values(), counter)

    def encoder(self, name: str, signals: Sequence[str]) -> Encoder:
        """``enc(values, counter=None) -> can.Message``: ``encode`` of ``name`` with the values
        given as a sequence in the order of ``signals`` (signals not named are 0; COUNTER and
        CRC in ``signals`` are ignored, as in ``encode``). For a sender that encodes the same
        frame every cycle (no dict per frame). Cached per (name, signals)."""
        signals = tuple(signals)
        key = (name, signals)
        enc = self._encoders.get(key)
        if enc is not None:
            return enc
        try:
            spec = self._by_name[name]
        except KeyError:
            raise CodecError(f"no message {name!r} in {self.dbc_path.name}") from None
        unknown = sorted(set(signals) - spec.names)
        if unknown:
            raise CodecError(f"{name}: no signal {unknown[0]!r} in this message")
        if len(set(signals)) != len(signals):
            raise CodecError(f"{name}: a signal is named twice in {signals}")
        slow = self._raw_values_slow

        def slow_raw(values: Sequence) -> dict[str, int]:
            if len(values) != len(signals):
                raise CodecError(f"{name}: {len(values)} values for {len(signals)} signals")
            return {**slow(spec, dict(zip(signals, values))), COUNTER_SIGNAL: 0, CRC_SIGNAL: 0}

        enc = _encode_function(spec, signals, self._tx_next, slow_raw)
        if len(self._encoders) < _MAX_ENCODERS:
            self._encoders[key] = enc
        return enc

    def group_encoder(self, frames: Sequence[tuple[str, Sequence[str]]]) -> GroupEncoder:
        """``enc(values, counter=None) -> list[can.Message]``: the frames named in `frames`
        ((name, signals) each), as their `encoder`s would build them, from one flat sequence
        of values (frame after frame, each in the order of its signals). For a sender of
        frames that go out together with one counter (the DAQ frames of a sample): one call
        and no slicing per frame. Cached per `frames`."""
        frames = tuple((name, tuple(signals)) for name, signals in frames)
        if not frames:
            raise CodecError("a frame group needs at least one frame")
        if len({name for name, _ in frames}) != len(frames):
            raise CodecError(f"a frame is named twice in {[name for name, _ in frames]}")
        key = ("group", frames)
        enc = self._encoders.get(key)
        if enc is not None:
            return enc
        single = [self.encoder(name, signals) for name, signals in frames]
        enc = _group_encode_function([self._by_name[name] for name, _ in frames], [sig for _, sig in frames],
                                     self._tx_next, single)
        if len(self._encoders) < _MAX_ENCODERS:
            self._encoders[key] = enc
        return enc

    def _raw_values_slow(self, spec: _Spec, values: Mapping) -> dict[str, int]:
        """The raw values of the generated encoder (`_encode_function`), with choice names and
        a signal-naming error for bad values."""
        raw = {}
        for sig, inv_factor, offset, scale, lo, hi in spec.enc:
            v = values.get(sig, 0.0)
            if isinstance(v, str):
                raw[sig] = self.choice_value(spec.name, sig, v)
                continue
            try:
                x = (float(v) * inv_factor - offset) / scale
            except (TypeError, ValueError):
                raise CodecError(f"{spec.name}.{sig}: not a number: {v!r}") from None
            if math.isnan(x):
                raise CodecError(f"{spec.name}.{sig}: value is NaN")
            raw[sig] = lo if x < lo else hi if x > hi else round(x)
        return raw

    def validate(self, name: str, values: Mapping[str, float | str]) -> None:
        """Raise CodecError naming the signal and its SI range when any value would not encode
        exactly as given: unknown signal or choice, NaN/inf, or outside the DBC range. For
        configuration and profile checks (cantools strict mode), not the hot path."""
        spec = self._spec(name)
        unit_values: dict[str, float] = {}
        for sig, v in values.items():
            if sig not in spec.names:
                raise CodecError(f"{name}: no signal {sig!r} in this message")
            if sig in (COUNTER_SIGNAL, CRC_SIGNAL):
                continue
            if isinstance(v, str):
                unit_values[sig] = self.choice_value(name, sig, v)
                continue
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise CodecError(f"{name}.{sig}: not a number: {v!r}") from None
            lo, hi = spec.ranges_si[sig]
            unit = spec.si_units[sig]
            tol = 1e-6 * abs(hi - lo)
            if not (lo - tol <= fv <= hi + tol):  # also catches NaN
                u = f" {unit}" if unit else ""
                raise CodecError(f"{name}.{sig} = {fv:g}{u} is outside its range [{lo:g}, {hi:g}]{u}")
            unit_values[sig] = fv / UNIT_FACTORS[spec.message.get_signal_by_name(sig).unit or ""][0]
        full = {s.name: unit_values.get(s.name, 0) for s in spec.message.signals}
        try:
            spec.message.encode(full, strict=True)
        except (cantools.database.EncodeError, ValueError, KeyError) as exc:
            raise CodecError(f"{name}: {exc}") from None

    def encode_strict(self, name: str, values: Mapping[str, float | str], counter: int | None = None) -> can.Message:
        """``validate`` then ``encode``: refuses (CodecError) instead of clipping."""
        self.validate(name, values)
        return self.encode(name, values, counter)

    # ------------------------------------------------------------------ decode
    def decode(self, msg: can.Message, now: float | None = None) -> Frame | None:
        """Check and decode one received frame; None (and a count in ``drops``) when dropped.

        ``now`` is the receiver's time on the clock of ``msg.timestamp``; when given, frames
        older than the message's max age are dropped as ``stale``. The codec never reads the
        clock itself.
        """
        if msg.is_error_frame:
            self._drop("error_frame", "error")
            return None
        aid = msg.arbitration_id
        if msg.is_remote_frame:
            self._drop("remote_frame", self._where(aid))
            return None
        if msg.is_extended_id:  # a 29-bit frame is never a rig frame, whatever its ID's low bits
            self._drop("extended_id", f"{aid:#x}x")
            return None
        spec = self._by_id.get(aid)
        if spec is None:
            self._drop("unknown_id", f"{aid:#x}")
            return None
        return spec.decode(msg, msg.data, now)

    def _where(self, frame_id: int) -> str:
        spec = self._by_id.get(frame_id)
        return spec.name if spec is not None else f"{frame_id:#x}"

    def _resync(self, reason: str, name: str, frame_id: int, timestamp: float) -> None:
        """A counter fault (repeat or skip): dropped and counted as ``reason``, and checked
        for a second sender. A skip right after a frame of this ID was dropped for its CRC or
        length is explained (that frame was lost); any other counter fault is not: a repeat,
        or a skip with no lost frame seen. INTEGRITY_RESYNCS unexplained ones within
        INTEGRITY_WINDOW_S (bus time) are a bus-integrity fault: two senders interleave
        their counters. One sender that stops and another that starts after it (a new run
        after a gap) gives one resync, not a fault."""
        self._drop(reason, name)
        if self._lost.pop(frame_id, False) and reason == "counter_skip":
            return None
        times = self._resyncs.get(frame_id)
        if times is None:
            times = self._resyncs[frame_id] = deque(maxlen=INTEGRITY_RESYNCS)
        times.append(timestamp)
        if len(times) == INTEGRITY_RESYNCS and times[-1] - times[0] <= INTEGRITY_WINDOW_S:
            times.clear()
            self.integrity_faults[name] = self.integrity_faults.get(name, 0) + 1
            if self.on_integrity is not None:
                self.on_integrity(name, f"{INTEGRITY_RESYNCS} counter faults of {name} within "
                                        f"{INTEGRITY_WINDOW_S:g} s: interleaved counters, a second sender")
        return None

    def _drop(self, reason: str, where: str) -> None:
        self.drops[reason] += 1
        per = self.drops_by_message.get(where)
        if per is None:
            if len(self.drops_by_message) >= _MAX_DROP_KEYS and where not in self._by_name:
                where = "other"  # a flood of random IDs; the DBC's messages keep their own keys
            per = self.drops_by_message.setdefault(where, dict.fromkeys(DROP_REASONS, 0))
        per[reason] += 1
        return None

    def decode_all(self, msgs: Iterable[can.Message], now: float | None = None) -> list[Frame]:
        """Decode several frames, keeping the accepted ones (in order)."""
        frames = []
        for msg in msgs:
            frame = self.decode(msg, now)
            if frame is not None:
                frames.append(frame)
        return frames

    # ------------------------------------------------------------------ state
    def reset_rx(self, name: str | None = None) -> None:
        """Forget the receive counter reference (all messages, or one): the next frame is
        accepted as the new reference. Use after a deliberate pause (re-arm, plant restart)."""
        if name is None:
            self._rx_last.clear()
        else:
            self._rx_last.pop(self._spec(name).frame_id, None)

    def reset_drops(self) -> None:
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self.drops_by_message = {}

    @property
    def ignored(self) -> int:
        """Error and remote frames (now drop reasons of their own; kept for old callers)."""
        return self.drops["error_frame"] + self.drops["remote_frame"]

    def saturation_lines(self, saturated: Mapping[str, int], what: str = "frames") -> list[str]:
        """One warning line per saturated signal (``saturated`` as `saturated` gives it): the
        signal, its range and how often it sat at an end, so no figure is clipped silently."""
        lines = []
        for sig, n in sorted(saturated.items()):
            spec = next((sp for sp in self._by_name.values() if sig in sp.sat_bounds), None)
            if spec is None:
                lines.append(f"{sig} sat at an end of its range in {n} {what}: its figures are clipped")
                continue
            lo, hi = spec.ranges_si[sig]
            unit = spec.si_units[sig]
            lines.append(f"{sig} sat at an end of its DBC range [{lo:g}, {hi:g}] {unit} in {n} {what}: "
                         f"its peak and RMS are clipped (the true value was beyond)")
        return lines

    @property
    def saturated(self) -> dict[str, int]:
        """Accepted frames whose physical signal sat at an end of its DBC range (clipped by
        the sender: the true value may be beyond), per signal name with a nonzero count. A
        lower end of 0 on an unsigned signal (0 A) is a floor, not counted."""
        return {sig: n for sig, n in self._saturated.items() if n}

    def reset_saturation(self) -> None:
        for sig in self._saturated:
            self._saturated[sig] = 0

    @property
    def total_drops(self) -> int:
        return sum(self.drops.values())
