"""Codec receive checks (every drop reason), encode rules (SI units, clipping, NaN, choices),
strict validation and the DBC load-time checks."""
from __future__ import annotations

import math

import can
import pytest

from rig import CORNERS
from rig.errors import CodecError
from rig.wire.codec import DROP_REASONS, Codec, corner_dict, corner_signals, corner_values

DAQ = ("DAQ_POST", "DAQ_DEFLECTION", "DAQ_ACCEL_WHEEL", "DAQ_TYRE_LOAD", "DAQ_ACCEL_BODY")


@pytest.fixture
def tx():
    return Codec()


@pytest.fixture
def rx():
    return Codec()


def _only(rx: Codec, reason: str, count: int = 1):
    assert rx.drops[reason] == count, rx.drops
    assert sum(rx.drops.values()) == count, rx.drops


def test_round_trip_in_si_units(tx, rx):
    msg = tx.encode("RIG_DRIVE_CMD", corner_dict("POST_SETPOINT", (0.01, -0.02, 0.1, -0.2048)))
    frame = rx.decode(msg)
    assert frame.name == "RIG_DRIVE_CMD" and frame.arbitration_id == tx.frame_id("RIG_DRIVE_CMD")
    assert corner_values(frame.values, "POST_SETPOINT") == pytest.approx((0.01, -0.02, 0.1, -0.2048), abs=1e-12)
    assert all(isinstance(v, float) for v in corner_values(frame.values, "POST_SETPOINT"))
    bench = rx.decode(tx.encode("BENCH_FORCE", {"FORCE": 1234.0, "ROD_DISP": -0.0125, "ROD_VEL": 0.5}))
    assert bench.values["ROD_VEL"] == pytest.approx(0.5)  # mm/s on the bus, m/s in code
    assert bench.values["ROD_DISP"] == pytest.approx(-0.0125)
    assert bench.values["FORCE"] == 1234.0


def test_missing_signals_default_to_zero(tx, rx):
    frame = rx.decode(tx.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 1.5}))
    assert corner_values(frame.values, "COIL_CURRENT") == pytest.approx((1.5, 0, 0, 0))


def test_choice_names_encode_and_decode_as_raw(tx, rx):
    frame = rx.decode(tx.encode("RIG_HEARTBEAT", {"MODE": "ESTOP"}))
    assert frame.values["MODE"] == 4
    assert rx.choice_name("RIG_HEARTBEAT", "MODE", frame.values["MODE"]) == "ESTOP"
    assert rx.choice_value("SHAKER_STATUS", "STATE", "INTERLOCK") == 3
    with pytest.raises(CodecError, match=r"MODE.*RUNNING"):
        tx.encode("RIG_HEARTBEAT", {"MODE": "RUNNING"})
    with pytest.raises(CodecError, match="COIL_CURRENT_FL"):
        tx.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": "RUN"})


def test_rolling_counter_and_given_counter(tx, rx):
    counters = [rx.decode(tx.encode("RIG_HEARTBEAT", {})).counter for _ in range(18)]
    assert counters == [i % 16 for i in range(18)]
    assert rx.decode(tx.encode("DAQ_POST", {}, counter=37)).counter == 5
    assert rx.decode(tx.encode("DAQ_POST", {})).counter == 6  # the rolling counter continues


def test_daq_frames_of_one_sample_share_the_counter(tx, rx):
    for sample in range(40):
        frames = [rx.decode(tx.encode(name, {}, counter=sample)) for name in DAQ]
        assert all(f is not None and f.counter == sample % 16 for f in frames)
    assert sum(rx.drops.values()) == 0


def test_unknown_id(rx):
    assert rx.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)) is None
    _only(rx, "unknown_id")
    assert rx.drops_by_message["0x7ff"]["unknown_id"] == 1


def test_known_number_as_extended_id_is_an_extended_id_drop(tx, rx):
    msg = tx.encode("RIG_HEARTBEAT", {})
    msg.is_extended_id = True
    assert rx.decode(msg) is None
    _only(rx, "extended_id")


@pytest.mark.parametrize("length", [0, 1, 7])
def test_wrong_length(tx, rx, length):
    msg = tx.encode("DAQ_POST", {"POST_DISP_FL": 0.01})
    msg.data = msg.data[:length] if length < 8 else msg.data
    msg.dlc = length
    assert rx.decode(msg) is None
    _only(rx, "wrong_length")


def test_too_long_frame_is_wrong_length(tx, rx):
    msg = tx.encode("SHAKER_STATUS", {"STATE": "READY"})
    msg.data = msg.data + b"\x00"
    assert rx.decode(msg) is None
    _only(rx, "wrong_length")


def test_bad_crc(tx, rx):
    msg = tx.encode("DAQ_ACCEL_BODY", {"BODY_ACCEL_FL": 1.0})
    msg.data[7] ^= 0x01
    assert rx.decode(msg) is None
    _only(rx, "bad_crc")
    assert rx.drops_by_message["DAQ_ACCEL_BODY"]["bad_crc"] == 1


def test_frame_from_another_id_fails_crc(tx, rx):
    """The data ID is in the CRC: DAQ_POST's bytes relabelled as DAQ_DEFLECTION are refused."""
    msg = tx.encode("DAQ_POST", {"POST_DISP_FL": 0.01})
    msg.arbitration_id = tx.frame_id("DAQ_DEFLECTION")
    assert rx.decode(msg) is None
    _only(rx, "bad_crc")


def test_counter_repeat(tx, rx):
    msg = tx.encode("RIG_DAMPER_CMD", {})
    assert rx.decode(msg) is not None
    assert rx.decode(msg) is None
    _only(rx, "counter_repeat")


def test_counter_skip_drops_then_resyncs(tx, rx):
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=0)) is not None
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=2)) is None  # skipped 1
    _only(rx, "counter_skip")
    frame = rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=3))  # in order after the new reference
    assert frame is not None and frame.counter == 3
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=4)) is not None
    _only(rx, "counter_skip")


def test_counter_tracking_is_per_message(tx, rx):
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=5)) is not None
    assert rx.decode(tx.encode("RIG_DRIVE_CMD", {}, counter=9)) is not None
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=6)) is not None
    assert rx.decode(tx.encode("RIG_DRIVE_CMD", {}, counter=10)) is not None
    assert sum(rx.drops.values()) == 0


def test_max_counter_delta_accepts_small_gaps(tx):
    rx = Codec(max_counter_delta=2)
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=0)) is not None
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=2)) is not None
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=5)) is None
    _only(rx, "counter_skip")


def test_reset_rx_accepts_any_next_counter(tx, rx):
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=0)) is not None
    rx.reset_rx("RIG_DAMPER_CMD")
    assert rx.decode(tx.encode("RIG_DAMPER_CMD", {}, counter=9)) is not None
    assert sum(rx.drops.values()) == 0


def test_stale_default_is_ten_cycle_times(tx, rx):
    assert rx.max_age("RIG_DAMPER_CMD") == pytest.approx(10 * 0.002)
    assert rx.max_age("DRV_STATUS") == pytest.approx(10 * 0.010)
    msg = tx.encode("RIG_DAMPER_CMD", {})
    msg.timestamp = 100.0
    assert rx.decode(msg, now=100.0 + 0.019) is not None
    old = tx.encode("RIG_DAMPER_CMD", {})
    old.timestamp = 100.0
    assert rx.decode(old, now=100.0 + 0.021) is None
    _only(rx, "stale")
    fresh = tx.encode("RIG_DAMPER_CMD", {})  # the stale frame moved the reference
    fresh.timestamp = 100.022
    assert rx.decode(fresh, now=100.023) is not None
    _only(rx, "stale")


def test_no_stale_check_without_now(tx, rx):
    msg = tx.encode("RIG_DAMPER_CMD", {})
    msg.timestamp = 0.0
    assert rx.decode(msg) is not None


def test_max_age_is_configurable(tx):
    rx = Codec(max_age={"RIG_HEARTBEAT": 0.5})
    assert rx.max_age("RIG_HEARTBEAT") == 0.5
    assert rx.max_age("RIG_DAMPER_CMD") == pytest.approx(0.02)
    msg = tx.encode("RIG_HEARTBEAT", {})
    msg.timestamp = 1.0
    assert rx.decode(msg, now=1.4) is not None
    assert Codec(max_age=0.001).max_age("DRV_STATUS") == 0.001
    with pytest.raises(CodecError, match="NOPE"):
        Codec(max_age={"NOPE": 1.0})


def test_error_remote_and_29_bit_frames_are_drops_of_their_own(tx, rx):
    """Issue 13: remote, error and extended frames were counted nowhere; a 29-bit frame that
    carries a contract ID (and a valid rig payload) is not a rig frame either."""
    good = tx.encode("RIG_DAMPER_CMD", corner_dict("COIL_CURRENT", (1.0,) * 4))
    assert rx.decode(can.Message(is_error_frame=True)) is None
    assert rx.decode(can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8)) is None
    assert rx.decode(can.Message(arbitration_id=0x100, data=good.data, is_extended_id=True)) is None
    assert rx.decode(can.Message(arbitration_id=0x1ABCDE00, data=bytes(8), is_extended_id=True)) is None
    assert {k: v for k, v in rx.drops.items() if v} == {"error_frame": 1, "remote_frame": 1, "extended_id": 2}
    assert rx.drops_by_message["RIG_DAMPER_CMD"]["remote_frame"] == 1
    assert rx.ignored == 2
    assert rx.decode(good) is not None  # none of them touched the counter reference


@pytest.mark.parametrize("name,sig,bad", [("RIG_HEARTBEAT", "MODE", (5, 6, 7)), ("SHAKER_STATUS", "STATE", (5, 6, 7)),
                                          ("SHAKER_STATUS", "CAUSE", (5, 9, 15)), ("DRV_LATCH", "CAUSE", (3, 7))])
def test_enum_values_outside_the_dbc_are_a_counted_drop(rx, name, sig, bad):
    from rig.wire import protection as e2e

    codec = Codec()
    message = codec.message(name)
    crc_index = next(s.start // 8 for s in message.signals if s.name == "CRC")
    for k, value in enumerate((*bad, 1)):
        raw = {s.name: 0 for s in message.signals}
        raw[sig], raw["COUNTER"] = value, k
        data = bytearray(message.encode(raw, scaling=False, strict=False))
        e2e.protect(message.frame_id, data, crc_index)
        out = rx.decode(can.Message(arbitration_id=message.frame_id, data=bytes(data), is_extended_id=False))
        if value == 1:  # a named value: accepted (the bad ones left the counter reference alone)
            assert out is not None and out.values[sig] == 1
        else:
            assert out is None
    assert rx.drops["bad_enum"] == len(bad) and rx.total_drops == len(bad)


def test_drop_keys_and_reset(tx, rx):
    assert set(rx.drops) == set(DROP_REASONS) == {
        "bad_crc", "counter_skip", "counter_repeat", "wrong_length", "unknown_id", "stale",
        "remote_frame", "error_frame", "extended_id", "bad_enum"}
    rx.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    rx.reset_drops()
    assert rx.total_drops == 0


def test_nan_is_refused_naming_the_signal(tx):
    with pytest.raises(CodecError, match=r"DEFLECTION_RL.*NaN"):
        tx.encode("DAQ_DEFLECTION", {"DEFLECTION_RL": math.nan})


def test_hot_path_clips_to_range(tx, rx):
    frame = rx.decode(tx.encode("RIG_DRIVE_CMD", corner_dict("POST_SETPOINT", (1.0, -1.0, math.inf, -math.inf))))
    assert corner_values(frame.values, "POST_SETPOINT") == pytest.approx((0.20475, -0.2048, 0.20475, -0.2048))
    frame = rx.decode(tx.encode("RIG_DAMPER_CMD", corner_dict("COIL_CURRENT", (-0.5, 9.0, 4.095, 0.0))))
    assert corner_values(frame.values, "COIL_CURRENT") == pytest.approx((0.0, 4.095, 4.095, 0.0))
    frame = rx.decode(tx.encode("RIG_HEARTBEAT", {"MODE": 7}))  # 3 bits, DBC range 0..4
    assert frame.values["MODE"] == 4


def test_unknown_message_or_signal(tx):
    with pytest.raises(CodecError, match="NOPE"):
        tx.encode("NOPE", {})
    with pytest.raises(CodecError, match="POST_SETPOINT_XX"):
        tx.encode("RIG_DRIVE_CMD", {"POST_SETPOINT_XX": 0.0})
    with pytest.raises(CodecError, match="not a number"):
        tx.encode("RIG_DRIVE_CMD", {"POST_SETPOINT_FL": None})


def test_strict_validation_names_signal_and_range(tx):
    with pytest.raises(CodecError) as info:
        tx.validate("RIG_DRIVE_CMD", {"POST_SETPOINT_RR": 0.3})
    text = str(info.value)
    assert "RIG_DRIVE_CMD.POST_SETPOINT_RR" in text and "0.3 m" in text and "0.20475" in text and "-0.2048" in text
    with pytest.raises(CodecError, match=r"COIL_CURRENT_FR.*4.095"):
        tx.encode_strict("RIG_DAMPER_CMD", {"COIL_CURRENT_FR": 4.2})
    with pytest.raises(CodecError, match="COIL_CURRENT_FL"):
        tx.validate("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": -0.001})
    with pytest.raises(CodecError, match="BODY_ACCEL_FL"):
        tx.validate("DAQ_ACCEL_BODY", {"BODY_ACCEL_FL": math.nan})
    with pytest.raises(CodecError, match="MODE"):
        tx.validate("RIG_HEARTBEAT", {"MODE": 5})
    with pytest.raises(CodecError, match="NOT_A_SIGNAL"):
        tx.validate("RIG_HEARTBEAT", {"NOT_A_SIGNAL": 0})


def test_strict_accepts_the_range_boundaries(tx, rx):
    values = corner_dict("POST_SETPOINT", (0.20475, -0.2048, 0.0, 0.1))
    tx.validate("RIG_DRIVE_CMD", values)
    frame = rx.decode(tx.encode_strict("RIG_DRIVE_CMD", values))
    assert corner_values(frame.values, "POST_SETPOINT") == pytest.approx((0.20475, -0.2048, 0.0, 0.1))
    tx.validate("RIG_HEARTBEAT", {"MODE": "RUN"})
    assert tx.signal_range("RIG_DAMPER_CMD", "COIL_CURRENT_FL") == pytest.approx((0.0, 4.095))
    assert tx.si_unit("DAQ_POST", "POST_DISP_FL") == "m"


def test_corner_helpers_follow_rig_corners():
    assert corner_signals("TYRE_LOAD") == tuple(f"TYRE_LOAD_{c}" for c in CORNERS)
    assert corner_values({"X_FL": 1, "X_FR": 2, "X_RL": 3, "X_RR": 4}, "X") == (1, 2, 3, 4)
    with pytest.raises(CodecError):
        corner_dict("X", (1, 2, 3))


def test_message_info(tx):
    assert tx.message("DAQ_TYRE_LOAD").length == 8
    assert tx.cycle_time("SHAKER_STATUS") == pytest.approx(0.020)
    assert tx.name_of(tx.frame_id("DRV_STATUS")) == "DRV_STATUS"
    assert tx.name_of(0x7FF) is None
    assert "BENCH_FORCE" in tx.names


# ---------------------------------------------------------------- DBC load-time checks
_BASE = '''VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 M: 8 A
 SG_ X : 0|16@1+ (0.05,0) [0|3000] "{unit}" B
 SG_ COUNTER : 48|4@1+ (1,0) [0|15] "" B
 SG_ CRC : {crc_start}|8@1+ (1,0) [0|255] "" B
'''


def _dbc(tmp_path, unit="mm", crc_start=56):
    path = tmp_path / "t.dbc"
    path.write_text(_BASE.format(unit=unit, crc_start=crc_start))
    return path


def test_dbc_with_misaligned_crc_is_refused(tmp_path):
    with pytest.raises(CodecError, match=r"M.CRC.*byte-aligned"):
        Codec(_dbc(tmp_path, crc_start=52))


def test_dbc_with_unknown_unit_is_refused(tmp_path):
    with pytest.raises(CodecError, match=r"M.X.*furlong"):
        Codec(_dbc(tmp_path, unit="furlong"))


def test_crc_position_comes_from_the_dbc(tmp_path):
    codec = Codec(_dbc(tmp_path, crc_start=40))  # CRC in byte 5, COUNTER in byte 6
    msg = codec.encode("M", {"X": 0.1})
    from crccheck.crc import Crc8SaeJ1850

    data = bytes(msg.data)
    assert data[5] == Crc8SaeJ1850.calc((256).to_bytes(2, "little") + data[:5] + data[6:])
    assert Codec(_dbc(tmp_path, crc_start=40)).decode(msg).values["X"] == pytest.approx(0.1)


def test_missing_dbc_is_one_line_error(tmp_path):
    with pytest.raises(CodecError, match="cannot load DBC"):
        Codec(tmp_path / "missing.dbc")


def test_drop_bookkeeping_stays_bounded_under_an_id_flood(rx):
    for fid in range(0x400, 0x7FF):
        rx.decode(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False))
    assert rx.drops["unknown_id"] == 0x7FF - 0x400
    assert len(rx.drops_by_message) <= 257 and rx.drops_by_message["other"]["unknown_id"] > 0


def test_decoded_values_are_the_nearest_float_to_the_decimal(tx, rx):
    """raw 1900 x 1 mA is 1.9 exactly as Python writes it (not 1.9000000000000001)."""
    frame = rx.decode(tx.encode("RIG_DAMPER_CMD", corner_dict("COIL_CURRENT", (1.9, 0.3, 0.007, 4.095))))
    assert corner_values(frame.values, "COIL_CURRENT") == (1.9, 0.3, 0.007, 4.095)
    frame = rx.decode(tx.encode("DAQ_DEFLECTION", corner_dict("DEFLECTION", (0.0123, -0.0456, 0.1, 0.00005))))
    assert corner_values(frame.values, "DEFLECTION") == (0.0123, -0.0456, 0.1, 0.00005)


_MIXED = '''VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 300 MIXED: 8 A
 SG_ Y : 7|16@0- (0.05,0) [-1000|1000] "mm" B
 SG_ X : 16|12@1+ (0.001,0) [0|4] "A" B
 SG_ COUNTER : 28|4@1+ (1,0) [0|15] "" B
 SG_ CRC : 39|8@0+ (1,0) [0|255] "" B
 SG_ Z : 40|16@1- (1,0) [-3000|3000] "N" B
BO_ 301 BIG: 4 A
 SG_ Y : 7|16@0- (0.05,0) [-1000|1000] "mm" B
 SG_ COUNTER : 19|4@0+ (1,0) [0|15] "" B
 SG_ CRC : 31|8@0+ (1,0) [0|255] "" B
'''


def test_motorola_and_mixed_layouts_match_cantools(tmp_path):
    from rig.wire import protection as e2e

    path = tmp_path / "mixed.dbc"
    path.write_text(_MIXED)
    tx, rx = Codec(path), Codec(path)
    for name, values, unit_values, crc_index in (
        ("MIXED", {"Y": -0.5125, "X": 1.234, "Z": -1500.0}, {"Y": -512.5, "X": 1.234, "Z": -1500}, 4),
        ("BIG", {"Y": 0.25}, {"Y": 250.0}, 3),
    ):
        msg = tx.encode(name, values, counter=9)
        expected = bytearray(tx.message(name).encode({**unit_values, "COUNTER": 9, "CRC": 0}, strict=False))
        e2e.protect(tx.frame_id(name), expected, crc_index)
        assert bytes(msg.data) == bytes(expected)
        frame = rx.decode(msg)
        assert frame.counter == 9
        for sig, v in values.items():
            assert frame.values[sig] == pytest.approx(v)
