"""Saturation: a decoded signal at an end of its DBC range is counted per signal (the sender
clipped it), reported by `rig run --json` as ``saturated`` and warned about by `rig run` and
`rig report` on stderr, one line per signal."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rig.wire.codec import Codec, corner_dict


def test_range_ends_are_counted_per_signal_and_mid_range_is_not():
    tx, rx = Codec(), Codec()
    lo, hi = rx.signal_range("DAQ_TYRE_LOAD", "TYRE_LOAD_FL")
    for fl in (hi + 500.0, lo - 1.0, hi, 0.5 * hi, lo + 2.0):
        assert rx.decode(tx.encode("DAQ_TYRE_LOAD", corner_dict("TYRE_LOAD", (fl, 10.0, -10.0, 0.0)))) is not None
    assert rx.saturated == {"TYRE_LOAD_FL": 3}
    rx.reset_saturation()
    assert rx.saturated == {}


def test_zero_amps_is_a_floor_not_a_saturation_but_the_top_of_the_range_is():
    tx, rx = Codec(), Codec()
    values = {**corner_dict("COIL_CURRENT", (0.0, 5.0, 1.0, 4.095)), "WATCHDOG": 0, "FAULT": 0, "FAILSAFE": 0}
    rx.decode(tx.encode("DRV_STATUS", values))
    assert rx.saturated == {"COIL_CURRENT_FR": 1, "COIL_CURRENT_RR": 1}


def test_dropped_frames_count_no_saturation():
    tx, rx = Codec(), Codec()
    msg = tx.encode("DAQ_ACCEL_WHEEL", corner_dict("WHEEL_ACCEL", (1e6, 0.0, 0.0, 0.0)))
    data = bytearray(msg.data)
    data[0] ^= 1
    msg.data = data
    assert rx.decode(msg) is None and rx.saturated == {}


def test_warning_lines_name_signal_range_and_count():
    lines = Codec().saturation_lines({"TYRE_LOAD_RR": 12, "WHEEL_ACCEL_FL": 3})
    assert len(lines) == 2
    assert lines[0].startswith("TYRE_LOAD_RR sat at an end of its DBC range [-8192, 8190] N in 12 frames")
    assert lines[1].startswith("WHEEL_ACCEL_FL sat at an end of its DBC range [-204.8, 204.75] m/s^2 in 3 frames")


def test_rig_run_and_rig_report_count_and_warn(tmp_path):
    """A plant whose load cell is far noisier than its range (sigma 6 kN on +-8192 N)
    saturates TYRE_LOAD_FL: the run reports the count, both commands warn, one line each."""
    cfg = tmp_path / "noisy.toml"
    cfg.write_text("[sensors]\nload_std_n = 6000.0\n")
    log = tmp_path / "run.mcap"
    run = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--duration", "1", "--controller", "passive",
                          "--plant-config", str(cfg), "--log", str(log), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    sat = summary["saturated"]
    assert set(sat) == {"TYRE_LOAD_FL"}, sat
    # P(|N(0, 6000)| > 8190) = 17 %: of ~560 samples some, not all
    assert 0 < sat["TYRE_LOAD_FL"] < summary["samples"]
    warned = [line for line in run.stderr.splitlines() if "warning: TYRE_LOAD_FL sat at an end" in line]
    assert len(warned) == 1 and f"in {sat['TYRE_LOAD_FL']} frames" in warned[0]
    rep = subprocess.run([sys.executable, "-m", "rig.cli", "report", str(log), "--no-plots", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["saturated"] == sat
    assert sum("rig report: warning: TYRE_LOAD_FL sat at an end" in line for line in rep.stderr.splitlines()) == 1


def test_report_of_a_log_without_summary_counts_the_sample_records(tmp_path):
    """A killed run's log has no summary: the sample records are counted against the DBC."""
    from rig.logs.mcaplog import McapLog, read_log
    from rig.logs.report import log_saturation

    path = tmp_path / "cut.mcap"
    log = McapLog(str(path), "rigvbus:x", {"rate_hz": 500.0})
    lo, hi = Codec().signal_range("DAQ_ACCEL_WHEEL", "WHEEL_ACCEL_RL")
    for k, v in enumerate((0.0, hi, lo, 3.0, hi)):
        log.write("sample", 0.002 * k, {"sample": k, "WHEEL_ACCEL_RL": v, "TYRE_LOAD_FL": 12.0})
    log.close()
    data = read_log(str(path))
    assert data.summary is None
    assert log_saturation(data) == ({"WHEEL_ACCEL_RL": 3}, "samples")


@pytest.mark.parametrize("prefix", ["WHEEL_ACCEL", "TYRE_LOAD"])
def test_the_issue_s_saturating_signals_now_have_room(prefix):
    """Issue 12: WHEEL_ACCEL sat at +-81.9 m/s^2 and TYRE_LOAD at +-4096 N on the default
    random drive; the DBC now gives them +-204.8 m/s^2 and +-8192 N."""
    codec = Codec()
    name = "DAQ_ACCEL_WHEEL" if prefix == "WHEEL_ACCEL" else "DAQ_TYRE_LOAD"
    lo, hi = codec.signal_range(name, f"{prefix}_FL")
    assert hi >= (200.0 if prefix == "WHEEL_ACCEL" else 8000.0) and lo <= -hi
