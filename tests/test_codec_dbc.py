"""The DBC itself (dbc/rig.dbc): DESIGN.md's message table, resolutions, comments, IDs."""
from __future__ import annotations

import re

import pytest

from rig import DBC_PATH
from rig.codec import Codec, load_database

DESIGN_MESSAGES = {
    "RIG_DAMPER_CMD", "RIG_DRIVE_CMD", "RIG_HEARTBEAT", "DAQ_ACCEL_BODY", "DAQ_ACCEL_WHEEL",
    "DAQ_DEFLECTION", "DAQ_POST", "DAQ_TYRE_LOAD", "DRV_STATUS", "SHAKER_STATUS", "BENCH_FORCE",
}
# DESIGN.md: resolution at least acceleration 0.02 m/s^2, displacement 0.05 mm, current 1 mA, force 1 N
MAX_RESOLUTION = {"m/s^2": 0.02, "mm": 0.05, "A": 0.001, "N": 1.0, "mm/s": 0.1}

DB = load_database(DBC_PATH)


def test_every_design_message_is_there_with_counter_and_crc():
    assert {m.name for m in DB.messages} == DESIGN_MESSAGES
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
            assert signal.conversion.scale <= MAX_RESOLUTION[signal.unit] + 1e-12, signal.name


def test_ids_are_unique_standard_and_commands_outrank_measurements():
    ids = {m.name: m.frame_id for m in DB.messages}
    assert len(set(ids.values())) == len(ids) and max(ids.values()) <= 0x7FF
    assert not any(m.is_extended_frame for m in DB.messages)
    commands = [ids[n] for n in ("RIG_HEARTBEAT", "RIG_DAMPER_CMD", "RIG_DRIVE_CMD")]
    measurements = [i for n, i in ids.items() if not n.startswith("RIG_")]
    assert ids["RIG_HEARTBEAT"] == min(ids.values()) and max(commands) < min(measurements)
