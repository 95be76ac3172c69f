"""The DBC itself (dbc/rig.dbc): DESIGN.md's message table, resolutions, comments, IDs."""
from __future__ import annotations

import re

import pytest

from rig import DBC_PATH
from rig.wire.codec import Codec, load_database

DESIGN_MESSAGES = {
    "RIG_DAMPER_CMD", "RIG_DRIVE_CMD", "RIG_HEARTBEAT", "DAQ_ACCEL_BODY", "DAQ_ACCEL_WHEEL",
    "DAQ_DEFLECTION", "DAQ_POST", "DAQ_TYRE_LOAD", "DRV_STATUS", "SHAKER_STATUS", "BENCH_FORCE", "DAQ_TIMING",
}
# beyond DESIGN.md's table: the latch reset (docs/safety.md)
EXTRA_MESSAGES = {"RIG_RESET", "DRV_LATCH", "DAQ_TIMING"}
# DESIGN.md: the quantisation stays at or below the sensor noise (plant defaults, [sensors]:
# 0.02 m/s^2, 0.05 mm, 1 mA, 1 N; bench rod velocity 0.1 mm/s): the quantisation std of a
# step q is q / sqrt(12)
SENSOR_NOISE = {"m/s^2": 0.02, "mm": 0.05, "A": 0.001, "N": 1.0, "mm/s": 0.1, "ms": 0.1}  # ms: DAQ_TIMING.LATE_MAX

DB = load_database(DBC_PATH)


def test_every_design_message_is_there_with_counter_and_crc():
    assert {m.name for m in DB.messages} == DESIGN_MESSAGES | EXTRA_MESSAGES
    Codec()  # validates COUNTER (4 bit) and CRC (byte-aligned 8 bit) in every frame


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_message_comment_gives_the_cycle_time(message):
    assert message.cycle_time and message.comment
    assert re.search(rf"[Cc]ycle {message.cycle_time} ms", message.comment), message.comment


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_every_signal_is_commented_with_unit_and_resolution(message):
    for signal in message.signals:
        assert signal.comment, f"{message.name}.{signal.name} has no comment"
        if signal.unit:
            assert f"[{signal.unit}]" in signal.comment
            assert f"resolution {signal.conversion.scale:g} {signal.unit}" in signal.comment


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_resolution_meets_design(message):
    for signal in message.signals:
        if signal.unit:
            assert signal.conversion.scale / 12 ** 0.5 <= SENSOR_NOISE[signal.unit] + 1e-12, signal.name


# peaks of the true (noise-free of quantisation) signals on the default drives: random
# 0.1-20 Hz and bump, passive, skyhook and controller I, quarter and full plant (measured
# 2026-12-18 on the plant with its sensors' output before encoding; DBC network comment)
DEFAULT_DRIVE_PEAKS = {"WHEEL_ACCEL": 142.0, "TYRE_LOAD": 5862.0, "BODY_ACCEL": 10.8,
                       "DEFLECTION": 72.3, "POST_DISP": 50.1}


@pytest.mark.parametrize("prefix", sorted(DEFAULT_DRIVE_PEAKS))
def test_daq_ranges_cover_the_default_drives_with_margin(prefix):
    """A saturated signal is a wrong number: every DAQ signal's range covers the default
    drives' peak with at least 25 % to spare."""
    for corner in ("FL", "FR", "RL", "RR"):
        name = f"{prefix}_{corner}"
        msg = next(m for m in DB.messages if any(s.name == name for s in m.signals))
        sig = msg.get_signal_by_name(name)
        assert min(-sig.minimum, sig.maximum) >= 1.25 * DEFAULT_DRIVE_PEAKS[prefix], name


def test_ids_are_unique_standard_and_commands_outrank_measurements():
    ids = {m.name: m.frame_id for m in DB.messages}
    assert len(set(ids.values())) == len(ids) and max(ids.values()) <= 0x7FF
    assert not any(m.is_extended_frame for m in DB.messages)
    commands = [ids[n] for n in ("RIG_HEARTBEAT", "RIG_DAMPER_CMD", "RIG_DRIVE_CMD")]
    measurements = [i for n, i in ids.items() if not n.startswith("RIG_")]
    assert ids["RIG_HEARTBEAT"] == min(ids.values()) and max(commands) < min(measurements)
