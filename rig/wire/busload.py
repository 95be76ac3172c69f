"""Worst-case CAN bus load computed from the DBC.

Classic CAN, 11-bit identifier, n data bytes, worst-case bit stuffing (Davis, Burns, Bril,
Lukkien 2007, "Controller Area Network (CAN) schedulability analysis: refuted, revisited
and revised", eq. 15 with g = 34 for standard IDs, including the 3-bit interframe space):

    C_bits(n) = 47 + 8 n + floor((34 + 8 n - 1) / 4)

CAN FD (used only if a DBC message is FD), standard ID, after ISO 11898-1:2015 frame format
with worst-case dynamic stuffing (one stuff bit per 4 bits) of the stuffed region and the
fixed stuff bits of the CRC field; arbitration phase at the nominal bitrate, data phase
(ESI .. CRC delimiter) at the data bitrate:

    nominal bits = 17 (SOF..BRS) + floor(16 / 4) + 2 (ACK, ACK delimiter) + 7 (EOF) + 3 (IFS)
    data bits    = 5 (ESI, DLC) + 8 n + floor((5 + 8 n) / 4) + 4 (stuff count)
                   + CRC (17 if n <= 16 else 21) + ceil((4 + CRC) / 4) + 1 (CRC delimiter)

Periods: messages marked ``RigPerLoopTick = 1`` in the DBC are sent once per loop tick, so
their period is 1 / rate (default: the DBC's ``RigLoopRateHz``); the others use their
``GenMsgCycleTime``. The bitrate is the DBC's ``Baudrate`` (default 1 Mbit/s).

A bus configuration is a set of nodes; a message is on that bus when its sender is one of
them (the bench node BENCH is not on the 4-post rig bus, and the DAQ is not on the bench).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rig import DBC_PATH
from rig.errors import CodecError
from rig.wire.codec import load_database

CONFIGURATIONS: dict[str, tuple[str, ...] | None] = {
    "4-post": ("RIG", "DRV", "SHAKER", "DAQ"),
    "bench": ("RIG", "DRV", "SHAKER", "BENCH"),
    "all": None,
}
"""Bus configurations by name -> sender nodes on that bus (None: every message summed)."""

LOAD_LIMIT = 0.60
"""DESIGN.md: worst-case bus load at the default loop rate must stay <= 60 % of the bitrate."""

DEFAULT_BITRATE = 1_000_000
DEFAULT_DATA_BITRATE = 2_000_000


def classic_frame_bits(n_bytes: int) -> int:
    """Worst-case bits of a classic CAN base-format frame with ``n_bytes`` (0..8) of data,
    stuff bits and 3-bit interframe space included (Davis et al. 2007)."""
    if not 0 <= n_bytes <= 8:
        raise CodecError(f"a classic CAN frame carries 0..8 bytes, not {n_bytes}")
    return 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4


def fd_frame_bits(n_bytes: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD base-format frame with BRS."""
    if n_bytes not in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
        raise CodecError(f"{n_bytes} bytes is not a CAN FD frame length")
    crc = 17 if n_bytes <= 16 else 21
    nominal = 17 + 16 // 4 + 2 + 7 + 3
    data = 5 + 8 * n_bytes + (5 + 8 * n_bytes) // 4 + 4 + crc + math.ceil((4 + crc) / 4) + 1
    return nominal, data


def frame_time(n_bytes: int, is_fd: bool, bitrate: float, data_bitrate: float) -> float:
    """Worst-case time on the bus of one frame [s]."""
    if not is_fd:
        return classic_frame_bits(n_bytes) / bitrate
    nominal, data = fd_frame_bits(n_bytes)
    return nominal / bitrate + data / data_bitrate


@dataclass
class LoadRow:
    """One message's share of the bus. ``bits`` are nominal-rate bit times per frame."""

    name: str
    frame_id: int
    sender: str
    length: int
    is_fd: bool
    period_s: float
    bits: float
    load: float  # fraction of the bitrate


@dataclass
class BusLoad:
    """Worst-case load of one bus configuration at one loop rate."""

    config: str
    nodes: tuple[str, ...] | None
    bitrate: float
    rate_hz: float
    rows: list[LoadRow] = field(default_factory=list)

    @property
    def load(self) -> float:
        """Total worst-case load as a fraction of the bitrate."""
        return sum(row.load for row in self.rows)

    @property
    def bits_per_second(self) -> float:
        return self.load * self.bitrate

    def to_dict(self) -> dict:
        return {
            "config": self.config, "nodes": list(self.nodes) if self.nodes else None,
            "bitrate": self.bitrate, "rate_hz": self.rate_hz, "load": self.load,
            "bits_per_second": self.bits_per_second, "limit": LOAD_LIMIT,
            "rows": [asdict(row) for row in self.rows],
        }


def _attr(attributes, name: str, default):
    attribute = attributes.get(name) if attributes else None
    return attribute.value if attribute is not None else default


def default_loop_rate(dbc_path: str | Path = DBC_PATH) -> float:
    """The DBC's ``RigLoopRateHz`` (the rig's default loop rate) [Hz]."""
    db = load_database(dbc_path)
    return float(_attr(db.dbc.attributes if db.dbc else None, "RigLoopRateHz", 500))


def bus_load(
    config: str = "4-post",
    rate_hz: float | None = None,
    dbc_path: str | Path = DBC_PATH,
    bitrate: float | None = None,
    data_bitrate: float | None = None,
) -> BusLoad:
    """Worst-case load of bus configuration ``config`` (see CONFIGURATIONS) at loop rate
    ``rate_hz`` (default: the DBC's) and ``bitrate`` [bit/s] (default: the DBC's Baudrate)."""
    if config not in CONFIGURATIONS:
        raise CodecError(f"unknown bus configuration {config!r} (known: {', '.join(CONFIGURATIONS)})")
    db = load_database(dbc_path)
    net = db.dbc.attributes if db.dbc else {}
    rate = float(rate_hz) if rate_hz is not None else default_loop_rate(dbc_path)
    if not rate > 0:
        raise CodecError(f"loop rate must be > 0 Hz, got {rate_hz}")
    rate_bits = float(bitrate or _attr(net, "Baudrate", DEFAULT_BITRATE))
    data_bits = float(data_bitrate or _attr(net, "BaudrateFD", DEFAULT_DATA_BITRATE))
    nodes = CONFIGURATIONS[config]
    result = BusLoad(config=config, nodes=nodes, bitrate=rate_bits, rate_hz=rate)
    for message in db.messages:
        # a message with several transmitters (BO_TX_BU_) is on a bus where one of them is
        senders = list(message.senders or ())
        on_bus = [s for s in senders if nodes is None or s in nodes]
        if nodes is not None and not on_bus:
            continue
        sender = on_bus[0] if on_bus else ""
        per_tick = _attr(message.dbc.attributes if message.dbc else None, "RigPerLoopTick", 0)
        if per_tick:
            period = 1.0 / rate
        elif message.cycle_time:
            period = message.cycle_time * 1e-3
        else:
            raise CodecError(f"{message.name}: no GenMsgCycleTime and not RigPerLoopTick")
        t_frame = frame_time(message.length, bool(message.is_fd), rate_bits, data_bits)
        result.rows.append(LoadRow(
            name=message.name, frame_id=message.frame_id, sender=sender,
            length=message.length, is_fd=bool(message.is_fd), period_s=period,
            bits=t_frame * rate_bits, load=t_frame / period,
        ))
    return result


def all_bus_loads(rate_hz: float | None = None, dbc_path: str | Path = DBC_PATH,
                  bitrate: float | None = None) -> dict[str, BusLoad]:
    """``bus_load`` of every configuration in CONFIGURATIONS."""
    return {name: bus_load(name, rate_hz, dbc_path, bitrate) for name in CONFIGURATIONS}


def format_table(loads: dict[str, BusLoad]) -> str:
    """Plain-text table: one block per configuration, one line per message, then the total."""
    lines = []
    for load in loads.values():
        nodes = " ".join(load.nodes) if load.nodes else "every message"
        lines.append(f"{load.config} ({nodes}) at {load.rate_hz:g} Hz, {load.bitrate / 1e6:g} Mbit/s")
        lines.append(f"  {'message':<16} {'id':>5} {'bytes':>5} {'period ms':>9} {'bits':>6} {'load %':>7}")
        for row in load.rows:
            lines.append(f"  {row.name:<16} {row.frame_id:#5x} {row.length:>5} {row.period_s * 1e3:>9.3g}"
                         f" {row.bits:>6.0f} {row.load * 100:>7.2f}")
        verdict = "ok" if load.load <= LOAD_LIMIT else f"OVER the {LOAD_LIMIT:.0%} limit"
        lines.append(f"  {'total':<16} {'':>5} {'':>5} {'':>9} {'':>6} {load.load * 100:>7.2f}  {verdict}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
