"""E2E layer (rig.wire.protection): CRC-8 SAE J1850 table and data-ID scheme, cross-checked with crccheck."""
from __future__ import annotations

import re

import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.errors import CodecError
from rig.wire import protection as e2e


def test_table_matches_crccheck_for_every_single_byte():
    for byte in range(256):
        assert e2e.crc8_sae_j1850(bytes([byte])) == Crc8SaeJ1850.calc(bytes([byte]))
    assert len(e2e.CRC8_TABLE) == 256 and e2e.CRC8_TABLE[0] == 0 and e2e.CRC8_TABLE[1] == 0x1D


def test_check_value_of_the_standard():
    # SAE J1850 / AUTOSAR CRC-8: check 0x4B over "123456789", magic check 0xC4
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B
    assert e2e.crc8_sae_j1850(b"") == 0x00  # init 0xFF xor-out 0xFF


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_crc_matches_crccheck(data):
    assert e2e.crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=1, max_size=8), st.data())
def test_frame_crc_is_crc_over_data_id_then_payload_without_crc_byte(frame_id, payload, data):
    index = data.draw(st.integers(0, len(payload) - 1))
    covered = frame_id.to_bytes(2, "little") + payload[:index] + payload[index + 1 :]
    assert e2e.frame_crc(frame_id, payload, index) == Crc8SaeJ1850.calc(covered)
    frame = e2e.protect(frame_id, bytearray(payload), index)
    assert e2e.check(frame_id, frame, index)
    assert not e2e.check(frame_id ^ 1, frame, index)  # a one-bit ID change is always caught


def test_data_id_makes_the_same_payload_differ_between_frame_ids():
    payload = bytearray(8)
    crcs = {e2e.frame_crc(fid, payload, 7) for fid in range(0x100, 0x110)}
    assert len(crcs) == 16


def test_data_id_must_fit_two_bytes():
    with pytest.raises(CodecError):
        e2e.data_id_bytes(0x10000)


def test_counter_helpers_wrap_at_16():
    assert e2e.next_counter(15) == 0
    assert e2e.counter_delta(15, 0) == 1
    assert e2e.counter_delta(3, 3) == 0
    assert e2e.counter_delta(3, 5) == 2
    assert e2e.counter_of(17) == 1 and e2e.counter_of(15) == 15


def test_the_counter_modulus_is_the_dbc_counter_length_and_the_codec_refuses_another(tmp_path):
    from rig import DBC_PATH
    from rig.wire.codec import Codec, load_database

    db = load_database()
    lengths = {m.name: m.get_signal_by_name("COUNTER").length for m in db.messages}
    assert set(lengths.values()) == {e2e.COUNTER_BITS} and e2e.COUNTER_MODULO == 2 ** e2e.COUNTER_BITS
    text = DBC_PATH.read_text()
    narrow = re.sub(r"SG_ COUNTER : (\d+)\|4@", r"SG_ COUNTER : \1|3@", text, count=1)  # a 3-bit counter
    assert narrow != text
    path = tmp_path / "narrow.dbc"
    path.write_text(narrow)
    with pytest.raises(CodecError, match="COUNTER: must be a 4-bit"):
        Codec(path)


class _Conv:
    def __init__(self, scale=1, offset=0):
        self.scale, self.offset = scale, offset


class _Sig:
    def __init__(self, start, length=8, byte_order="little_endian", signed=False, scale=1):
        self.name, self.start, self.length = "CRC", start, length
        self.byte_order, self.is_signed, self.conversion = byte_order, signed, _Conv(scale)


@pytest.mark.parametrize(
    "signal, length, index",
    [(_Sig(56), 8, 7), (_Sig(16), 3, 2), (_Sig(0), 8, 0), (_Sig(63, byte_order="big_endian"), 8, 7),
     (_Sig(7, byte_order="big_endian"), 8, 0)],
)
def test_crc_byte_index_of_aligned_signals(signal, length, index):
    assert e2e.crc_byte_index(signal, length, "M") == index


@pytest.mark.parametrize(
    "signal, length, words",
    [(_Sig(52), 8, "byte-aligned"), (_Sig(56, length=7), 8, "8 bits"), (_Sig(56, signed=True), 8, "unsigned"),
     (_Sig(56, scale=2), 8, "unscaled"), (_Sig(56), 7, "outside"), (_Sig(56, byte_order="big_endian"), 8, "byte-aligned")],
)
def test_crc_byte_index_refuses_misplaced_crc(signal, length, words):
    with pytest.raises(CodecError, match=words) as info:
        e2e.crc_byte_index(signal, length, "MSG")
    assert "MSG.CRC" in str(info.value)
