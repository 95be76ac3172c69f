"""End-to-end protection of CAN frames: CRC-8 SAE J1850 over a data ID, and a rolling counter.

The scheme is in the manner of AUTOSAR E2E profile 1 (dbc/rig.dbc, network comment):

- CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection
  (check value 0x4B for b"123456789").
- The data ID is the 11-bit frame ID as 2 bytes, little endian, prepended to the payload.
- The CRC covers the data ID and then every payload byte except the CRC byte itself.
- COUNTER is 4 bits (COUNTER_BITS, the DBC's COUNTER signals: the codec refuses another length),
  +1 (mod COUNTER_MODULO = 16) per frame sent; receivers drop a repeated or skipped value.
  This module is the one home of that modulus (:func:`counter_of`, :func:`next_counter`,
  :func:`counter_delta`, COUNTER_MASK for generated code).

The codec (rig.wire.codec) finds the CRC byte from the DBC's ``CRC`` signal with
:func:`crc_byte_index`, which refuses a CRC that is not one whole byte.
"""
from __future__ import annotations

from rig.errors import CodecError

POLY = 0x1D
INIT = 0xFF
XOR_OUT = 0xFF
COUNTER_BITS = 4
"""Length of every frame's COUNTER signal in dbc/rig.dbc (rig.wire.codec checks each message)."""
COUNTER_MODULO = 1 << COUNTER_BITS
COUNTER_MASK = COUNTER_MODULO - 1


def _make_table(poly: int = POLY) -> bytes:
    """256-entry table of the MSB-first CRC-8 with generator ``poly``."""
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


CRC8_TABLE: bytes = _make_table()
"""Lookup table: ``TABLE[crc ^ byte]`` is the register after feeding ``byte``."""


def crc8_update(crc: int, data: bytes | bytearray, table: bytes = CRC8_TABLE) -> int:
    """Feed ``data`` into the CRC register ``crc`` (no final XOR) and return the register."""
    for b in data:
        crc = table[crc ^ b]
    return crc


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """Plain CRC-8 SAE J1850 of ``data`` (init 0xFF, final XOR 0xFF)."""
    return crc8_update(INIT, data) ^ XOR_OUT


def data_id_bytes(frame_id: int) -> bytes:
    """The 2-byte little-endian data ID of a frame ID."""
    if not 0 <= frame_id <= 0xFFFF:
        raise CodecError(f"frame ID {frame_id:#x} does not fit the 2-byte E2E data ID")
    return frame_id.to_bytes(2, "little")


def data_id_register(frame_id: int) -> int:
    """CRC register after the data ID: the per-message start value of the payload CRC."""
    return crc8_update(INIT, data_id_bytes(frame_id))


def payload_crc(register: int, data: bytes | bytearray, crc_index: int) -> int:
    """CRC of every byte of ``data`` except ``data[crc_index]``, starting from ``register``
    (data_id_register of the frame ID, computed once per message). The reference form: the
    codec generates the same computation per message (``rig.wire.codec._crc_lines``)."""
    table = CRC8_TABLE
    crc = register
    for b in data[:crc_index]:
        crc = table[crc ^ b]
    for b in data[crc_index + 1 :]:
        crc = table[crc ^ b]
    return crc ^ XOR_OUT


def frame_crc(frame_id: int, data: bytes | bytearray, crc_index: int) -> int:
    """CRC of a frame: data ID, then every byte of ``data`` except ``data[crc_index]``."""
    return payload_crc(data_id_register(frame_id), data, crc_index)


def protect(frame_id: int, data: bytearray, crc_index: int) -> bytearray:
    """Write the frame CRC into ``data[crc_index]`` (in place) and return ``data``."""
    data[crc_index] = frame_crc(frame_id, data, crc_index)
    return data


def check(frame_id: int, data: bytes | bytearray, crc_index: int) -> bool:
    """True when ``data[crc_index]`` is the right CRC for the rest of the frame."""
    return len(data) > crc_index and data[crc_index] == frame_crc(frame_id, data, crc_index)


def crc_byte_index(signal, length: int, message_name: str = "?") -> int:
    """Byte index of a cantools CRC ``signal`` in a ``length``-byte frame.

    The CRC must be exactly 8 bits, unsigned, unscaled and on a byte boundary; anything else
    raises CodecError (checked once when the DBC is loaded).
    """
    where = f"{message_name}.{signal.name}"
    if signal.length != 8:
        raise CodecError(f"{where}: the CRC must be 8 bits, the DBC gives {signal.length}")
    if signal.is_signed or signal.conversion.scale != 1 or signal.conversion.offset != 0:
        raise CodecError(f"{where}: the CRC must be an unsigned, unscaled 8-bit signal")
    if signal.byte_order == "little_endian":
        aligned, index = signal.start % 8 == 0, signal.start // 8
    else:  # Motorola: the DBC start bit is the MSB of the signal
        aligned, index = signal.start % 8 == 7, signal.start // 8
    if not aligned:
        raise CodecError(f"{where}: the CRC is not byte-aligned (start bit {signal.start})")
    if not 0 <= index < length:
        raise CodecError(f"{where}: the CRC byte {index} is outside the {length}-byte frame")
    return index


def counter_of(n: int) -> int:
    """The COUNTER value of the n-th frame or sample (n mod 16)."""
    return n % COUNTER_MODULO


def next_counter(counter: int) -> int:
    """The rolling counter after ``counter``."""
    return (counter + 1) % COUNTER_MODULO


def counter_delta(previous: int, current: int) -> int:
    """Steps from ``previous`` to ``current`` modulo 16: 1 is in order, 0 a repeat, else a skip."""
    return (current - previous) % COUNTER_MODULO
