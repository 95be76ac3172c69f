"""Property tests of the codec over every message of the DBC (hypothesis):
round trips within half an LSB, agreement with plain cantools, CRC error detection,
length checks and robustness against arbitrary frames."""
from __future__ import annotations

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.errors import CodecError
from rig.wire import protection as e2e
from rig.wire.codec import COUNTER_SIGNAL, CRC_SIGNAL, UNIT_FACTORS, Codec

CODEC = Codec()
NAMES = CODEC.names
PROPS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PER_MESSAGE = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
every_message = pytest.mark.parametrize("name", NAMES)


def _payload_signals(name):
    return [s for s in CODEC.message(name).signals if s.name not in (COUNTER_SIGNAL, CRC_SIGNAL)]


def _lsb_si(name, signal) -> float:
    return abs(signal.conversion.scale) * UNIT_FACTORS[signal.unit or ""][0]


@st.composite
def message_values(draw, names=NAMES):
    """(message name, SI values within range, counter)."""
    name = draw(st.sampled_from(names))
    values = {}
    for signal in _payload_signals(name):
        lo, hi = CODEC.signal_range(name, signal.name)
        if signal.conversion.choices and draw(st.booleans()):
            values[signal.name] = draw(st.sampled_from([str(c) for c in signal.conversion.choices.values()]))
        elif signal.unit:
            values[signal.name] = draw(st.floats(lo, hi, allow_nan=False))
        else:
            values[signal.name] = draw(st.integers(int(lo), int(hi)))
    return name, values, draw(st.integers(0, 15))


@every_message
@PER_MESSAGE
@given(data=st.data())
def test_round_trip_within_half_an_lsb(name, data):
    _, values, counter = data.draw(message_values([name]))
    frame = Codec().decode(CODEC.encode(name, values, counter))
    assert frame is not None and frame.name == name and frame.counter == counter
    for signal in _payload_signals(name):
        sent = values[signal.name]
        if isinstance(sent, str):
            sent = CODEC.choice_value(name, signal.name, sent)
        half = _lsb_si(name, signal) / 2
        assert abs(frame.values[signal.name] - sent) <= half * (1 + 1e-9) + 1e-15, signal.name


@PROPS
@given(message_values())
def test_encode_is_cantools_encode_plus_e2e(case):
    """The fast path packs exactly what cantools.Message.encode packs (DBC units), then the CRC."""
    name, values, counter = case
    message = CODEC.message(name)
    unit_values = {COUNTER_SIGNAL: counter, CRC_SIGNAL: 0}
    for signal in _payload_signals(name):
        v = values[signal.name]
        unit_values[signal.name] = v if isinstance(v, str) else v * (1.0 / UNIT_FACTORS[signal.unit or ""][0])
    expected = bytearray(message.encode(unit_values, strict=False))
    crc_index = e2e.crc_byte_index(message.get_signal_by_name(CRC_SIGNAL), message.length)
    e2e.protect(message.frame_id, expected, crc_index)
    assert bytes(CODEC.encode(name, values, counter).data) == bytes(expected)


@PROPS
@given(message_values())
def test_decode_is_cantools_decode_in_si(case):
    name, values, counter = case
    msg = CODEC.encode(name, values, counter)
    reference = CODEC.message(name).decode(bytes(msg.data), decode_choices=False)
    frame = Codec().decode(msg)
    assert set(frame.values) == set(reference)
    for signal in CODEC.message(name).signals:
        factor = UNIT_FACTORS[signal.unit or ""][0]
        assert frame.values[signal.name] == pytest.approx(reference[signal.name] * factor, rel=1e-12, abs=1e-15)


@every_message
@PER_MESSAGE
@given(data=st.data())
def test_crc_detects_any_single_bit_flip(name, data):
    _, values, counter = data.draw(message_values([name]))
    msg = CODEC.encode(name, values, counter)
    bit = data.draw(st.integers(0, 8 * len(msg.data) - 1))
    msg.data[bit // 8] ^= 1 << (bit % 8)
    rx = Codec()
    assert rx.decode(msg) is None
    assert rx.drops["bad_crc"] == 1


@PROPS
@given(message_values(), st.data())
def test_crc_detects_any_burst_up_to_8_bits(case, data):
    name, values, counter = case
    msg = CODEC.encode(name, values, counter)
    nbits = 8 * len(msg.data)
    width = data.draw(st.integers(1, 8))
    pattern = data.draw(st.integers(0, (1 << width) - 1).filter(lambda p: p & 1 and p >> (width - 1)))
    shift = data.draw(st.integers(0, nbits - width))
    word = int.from_bytes(msg.data, "big") ^ (pattern << shift)
    msg.data = bytearray(word.to_bytes(len(msg.data), "big"))
    rx = Codec()
    assert rx.decode(msg) is None and rx.drops["bad_crc"] == 1


@every_message
@PER_MESSAGE
@given(data=st.data())
def test_any_length_change_is_rejected(name, data):
    _, values, counter = data.draw(message_values([name]))
    msg = CODEC.encode(name, values, counter)
    length = data.draw(st.integers(0, 64).filter(lambda n: n != len(msg.data)))
    payload = bytes(msg.data)
    msg.data = bytearray((payload * 9)[:length])
    rx = Codec()
    assert rx.decode(msg) is None and rx.drops["wrong_length"] == 1


@PROPS
@given(st.sampled_from(NAMES), st.data())
def test_any_payload_with_a_valid_crc_decodes_without_error(name, data):
    """Arbitrary bits with a correct CRC (a misbehaving node) are decoded, never raise; the one
    refusal is an enum value the DBC does not define (MODE 5-7, ...), counted as bad_enum."""
    message = CODEC.message(name)
    payload = bytearray(data.draw(st.binary(min_size=message.length, max_size=message.length)))
    crc_index = e2e.crc_byte_index(message.get_signal_by_name(CRC_SIGNAL), message.length)
    e2e.protect(message.frame_id, payload, crc_index)
    rx = Codec()
    frame = rx.decode(can.Message(arbitration_id=message.frame_id, data=payload, is_extended_id=False))
    if frame is None:
        raw = message.decode(bytes(payload), decode_choices=False, scaling=False)
        undefined = [s.name for s in message.signals if s.choices and raw[s.name] not in s.choices]
        assert undefined and {k: v for k, v in rx.drops.items() if v} == {"bad_enum": 1}, (undefined, rx.drops)
    else:
        assert frame.values[CRC_SIGNAL] == payload[crc_index]


@PROPS
@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_arbitrary_frames_never_raise(frame_id, payload, extended):
    rx = Codec()
    frame = rx.decode(can.Message(arbitration_id=frame_id, data=payload, is_extended_id=extended))
    assert frame is not None or sum(rx.drops.values()) == 1


@PROPS
@given(st.sampled_from(NAMES), st.data())
def test_strict_refuses_out_of_range_and_names_the_signal(name, data):
    signal = data.draw(st.sampled_from(list(_payload_signals(name))))
    lo, hi = CODEC.signal_range(name, signal.name)
    span = hi - lo
    value = data.draw(st.one_of(st.floats(hi + 0.01 * span + 1e-9, hi + 10 * span + 1),
                                st.floats(lo - 10 * span - 1, lo - 0.01 * span - 1e-9)))
    with pytest.raises(CodecError, match=f"{name}.{signal.name}"):
        CODEC.validate(name, {signal.name: value})
    with pytest.raises(CodecError, match=signal.name):
        CODEC.encode_strict(name, {signal.name: value})
    frame = Codec().decode(CODEC.encode(name, {signal.name: value}))  # hot path clips instead
    assert frame.values[signal.name] == pytest.approx(hi if value > hi else lo)


@PROPS
@given(message_values())
def test_strict_accepts_every_in_range_value(case):
    name, values, counter = case
    CODEC.validate(name, values)
    assert bytes(CODEC.encode_strict(name, values, counter).data) == bytes(CODEC.encode(name, values, counter).data)
