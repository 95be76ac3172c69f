"""Worst-case bus load from the DBC (rig.wire.busload) and `rig busload`.

The default loop rate is 500 Hz, not 1 kHz, because of this test: on classic CAN at
1 Mbit/s the 4-post rig sends 7 eight-byte frames and a heartbeat per tick, which with
worst-case stuffing needs 1020 bit times per tick: 51 % at 500 Hz, 102 % (impossible) at 1 kHz.
"""
from __future__ import annotations

import argparse
import json

import pytest

from rig import DBC_PATH
from rig.errors import CodecError
from rig.wire.busload import (
    CONFIGURATIONS,
    LOAD_LIMIT,
    all_bus_loads,
    bus_load,
    classic_frame_bits,
    default_loop_rate,
    fd_frame_bits,
    format_table,
    frame_time,
)
from rig.wire.codec import load_database


def test_classic_worst_case_frame_bits():
    # Davis et al. 2007: 135 bits for 8 bytes, 55 for 0 bytes (with 3-bit interframe space)
    assert classic_frame_bits(8) == 135
    assert classic_frame_bits(0) == 55
    assert [classic_frame_bits(n) for n in range(9)] == [47 + 8 * n + (33 + 8 * n) // 4 for n in range(9)]
    with pytest.raises(CodecError):
        classic_frame_bits(9)


def test_fd_frame_is_faster_per_byte_with_a_faster_data_phase():
    classic_8 = frame_time(8, False, 1e6, 1e6)
    fd_64 = frame_time(64, True, 1e6, 4e6)
    assert fd_64 < 8 * classic_8  # 64 bytes in one FD frame beat 8 classic frames
    nominal, data = fd_frame_bits(64)
    assert data > 8 * 64 and nominal > 30
    with pytest.raises(CodecError):
        fd_frame_bits(9)


def test_default_rate_and_bitrate_come_from_the_dbc():
    assert default_loop_rate() == 500.0
    load = bus_load("4-post")
    assert load.rate_hz == 500.0 and load.bitrate == 1_000_000


@pytest.mark.parametrize("config", ["4-post", "bench"])
def test_worst_case_load_at_default_rate_is_within_the_limit(config):
    load = bus_load(config)
    assert load.load <= LOAD_LIMIT, format_table({config: load})


def test_configurations_hold_the_right_frames():
    db = load_database(DBC_PATH)
    rig = {row.name for row in bus_load("4-post").rows}
    bench = {row.name for row in bus_load("bench").rows}
    every = {row.name for row in bus_load("all").rows}
    assert every == {m.name for m in db.messages}
    assert "BENCH_FORCE" not in rig and "BENCH_FORCE" in bench
    # the DAQ sample frames are not on the bench; DAQ_TIMING has two transmitters (DAQ and
    # BENCH, BO_TX_BU_) and is on both buses
    assert not any(name.startswith("DAQ_") for name in bench - {"DAQ_TIMING"})
    assert "DAQ_TIMING" in rig and "DAQ_TIMING" in bench
    assert {"RIG_HEARTBEAT", "RIG_DAMPER_CMD", "RIG_DRIVE_CMD", "DRV_STATUS", "SHAKER_STATUS"} <= rig & bench
    assert set(CONFIGURATIONS) == {"4-post", "bench", "all"}


def test_load_is_the_sum_of_frames_over_their_periods():
    load = bus_load("4-post", rate_hz=500)
    # 7 x 8-byte frames and a 2-byte heartbeat per 2 ms tick, DRV_STATUS 8 bytes / 10 ms,
    # SHAKER_STATUS 5 bytes / 20 ms, DRV_LATCH 4 bytes / 20 ms, RIG_RESET 6 bytes / 100 ms at most, DAQ_TIMING 8 bytes / 100 ms
    expected = (7 * 135 + 75) / 2e-3 + 135 / 10e-3 + 105 / 20e-3 + 95 / 20e-3 + 115 / 100e-3 + 135 / 100e-3
    assert load.bits_per_second == pytest.approx(expected)
    assert load.load == pytest.approx(expected / 1e6)


def test_1khz_would_overload_the_4post_bus_hence_500hz():
    """Why the default loop rate is 500 Hz: at 1 kHz the 4-post rig needs > 100 % of 1 Mbit/s."""
    at_1k = bus_load("4-post", rate_hz=1000)
    assert at_1k.load > 1.0
    assert bus_load("4-post", rate_hz=500).load <= LOAD_LIMIT


def test_status_frames_keep_their_cycle_when_the_rate_changes():
    rows = {row.name: row for row in bus_load("all", rate_hz=250).rows}
    assert rows["DRV_STATUS"].period_s == pytest.approx(0.010)
    assert rows["SHAKER_STATUS"].period_s == pytest.approx(0.020)
    assert rows["RIG_DAMPER_CMD"].period_s == pytest.approx(0.004)


def test_bad_inputs_are_one_line_errors():
    with pytest.raises(CodecError, match="configuration"):
        bus_load("car")
    with pytest.raises(CodecError, match="rate"):
        bus_load("4-post", rate_hz=0)


def test_cli_prints_json_for_every_configuration(capsys):
    from rig.commands import add_commands
    from rig.commands import busload as command

    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers(), [command.COMMAND])
    args = parser.parse_args(["busload", "--json", "--rate", "1000"])
    assert args.func(args) == 1  # the 4-post rig is over the limit at 1 kHz: exit 1
    out = json.loads(capsys.readouterr().out)
    assert set(out) == set(CONFIGURATIONS)
    assert out["4-post"]["load"] > 1.0 and out["4-post"]["rate_hz"] == 1000
    assert out["4-post"]["load"] == pytest.approx(sum(r["load"] for r in out["4-post"]["rows"]))
    args = parser.parse_args(["busload", "--config", "bench"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "BENCH_FORCE" in text and "DAQ_POST" not in text and "ok" in text


def test_table_marks_an_overloaded_bus():
    assert "OVER" in format_table(all_bus_loads(rate_hz=1000))
    assert "OVER" not in format_table({"4-post": bus_load("4-post"), "bench": bus_load("bench")})
