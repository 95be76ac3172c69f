"""`rig export`: each format read back with its own library (csv, scipy.io, asammdf,
python-can's readers) and compared, frame for frame and value for value, with the MCAP log."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import can
import numpy as np
import pytest

from rig import DBC_PATH
from rig.logs.mcaplog import read_log
from rig.loop.run import RunConfig, execute

RIG = [sys.executable, "-m", "rig.cli"]


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("exp") / "run.mcap"
    s = execute(RunConfig(controller="I", profile="random", duration=1.5, log=str(log)))
    assert s["exit_reason"] == "completed" and s["frames"]["incomplete_samples"] == 0
    return log, read_log(log)


def _export(log, fmt, out, *extra):
    done = subprocess.run([*RIG, "export", str(log), "--to", fmt, "--out", str(out), "--json", *extra],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.is_file()
    return json.loads(done.stdout)


def _body_frames(data):
    return [f for f in data.frames if f.direction == "rx" and f.arbitration_id == 0x200]


def _samples(data):
    """The loop's decoded samples (/rig/sample), one per DAQ body frame it processed."""
    return [r for _, r in data.topic("sample")]


def _tail_only(exported: int, samples: list) -> int:
    """The export holds every DAQ sample on the bus: the loop's samples, then at most the one
    the plant sent as the run ended (logged by the drain, never processed)."""
    assert 0 <= exported - len(samples) <= 1, (exported, len(samples))
    return len(samples)


def test_csv_one_row_per_sample_si_values_time_from_zero(run_log, tmp_path):
    log, data = run_log
    out = tmp_path / "run.csv"
    info = _export(log, "csv", out)
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert header[0] == "t [s]" and "BODY_ACCEL_FL [m/s^2]" in header and "DEFLECTION_FL [m]" in header
    assert "RIG_DAMPER_CMD__COIL_CURRENT_FL [A]" in header and "DRV_STATUS__COIL_CURRENT_FL [A]" in header
    assert not any(h.startswith(("COUNTER", "CRC")) for h in header)
    assert len(body) == len(_body_frames(data)) == info["rows"]
    t = [float(r[0]) for r in body]
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.002)  # lockstep: simulated time
    samples = _samples(data)
    n = _tail_only(len(body), samples)
    for name in ("BODY_ACCEL_FL", "DEFLECTION_FL", "TYRE_LOAD_FL", "POST_DISP_FL", "WHEEL_ACCEL_FL"):
        col = header.index(next(h for h in header if h.startswith(name + " ")))
        got = [float(r[col]) for r in body[:n]]
        assert got == pytest.approx([s[name] for s in samples], rel=1e-12, abs=1e-12)
    assert max(abs(float(r[header.index("DEFLECTION_FL [m]")])) for r in body) > 1e-4


def test_mat_reads_back_with_scipy(run_log, tmp_path):
    from scipy.io import loadmat

    log, data = run_log
    out = tmp_path / "run.mat"
    _export(log, "mat", out, "--signals", "BODY_ACCEL_*,TYRE_LOAD_FL")
    mat = loadmat(out)
    assert sorted(k for k in mat if not k.startswith("__")) == sorted(
        ["t", "units", "TYRE_LOAD_FL"] + [f"BODY_ACCEL_{c}" for c in ("FL", "FR", "RL", "RR")])
    samples = _samples(data)
    n = _tail_only(len(mat["t"]), samples)
    assert mat["t"].ravel()[0] == 0.0
    assert mat["BODY_ACCEL_FL"].ravel()[:n] == pytest.approx([s["BODY_ACCEL_FL"] for s in samples], rel=1e-12, abs=1e-12)
    assert str(mat["units"]["TYRE_LOAD_FL"][0, 0][0]) == "N"


def test_mf4_bus_logging_decodes_with_asammdf(run_log, tmp_path):
    from asammdf import MDF

    log, data = run_log
    out = tmp_path / "run.mf4"
    info = _export(log, "mf4", out)
    assert info["frames"] == len(data.frames)
    mdf = MDF(out)
    groups = [g for g in mdf.groups if any(ch.name == "CAN_DataFrame" for ch in g.channels)]
    assert len(groups) == 1
    ids = mdf.get("CAN_DataFrame.ID").samples
    assert len(ids) == len(data.frames) and list(ids[:50]) == [f.arbitration_id for f in data.frames[:50]]
    decoded = mdf.extract_bus_logging({"CAN": [(str(DBC_PATH), 0)]})
    samples = _samples(data)
    accel = decoded.get("BODY_ACCEL_FL").samples
    n = _tail_only(len(accel), samples)
    assert accel[:n] == pytest.approx([s["BODY_ACCEL_FL"] for s in samples], rel=1e-9, abs=1e-9)
    defl_mm = decoded.get("DEFLECTION_FL").samples  # the DBC's unit
    assert defl_mm[:n] * 1e-3 == pytest.approx([s["DEFLECTION_FL"] for s in samples], rel=1e-9, abs=1e-12)
    mdf.close()
    decoded.close()


@pytest.mark.parametrize("fmt,reader", [("blf", can.BLFReader), ("asc", can.ASCReader)])
def test_blf_and_asc_hold_every_frame(run_log, tmp_path, fmt, reader):
    log, data = run_log
    out = tmp_path / f"run.{fmt}"
    info = _export(log, fmt, out)
    assert info["frames"] == len(data.frames)
    msgs = list(reader(str(out)))
    assert len(msgs) == len(data.frames)
    assert [(m.arbitration_id, bytes(m.data), m.is_rx) for m in msgs] == \
        [(f.arbitration_id, f.data, f.direction == "rx") for f in data.frames]
    t0 = data.frames[0].t
    assert msgs[-1].timestamp - msgs[0].timestamp == pytest.approx(data.frames[-1].t - t0, abs=1e-5)


def test_bad_export_requests_are_one_line_errors(run_log, tmp_path):
    log, _ = run_log
    done = subprocess.run([*RIG, "export", str(log), "--to", "csv", "--signals", "NO_SUCH_SIGNAL",
                           "--out", str(tmp_path / "x.csv")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and done.stderr.count("\n") == 1 and "NO_SUCH_SIGNAL" in done.stderr
    done = subprocess.run([*RIG, "export", str(tmp_path / "missing.mcap"), "--to", "asc"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "does not exist" in done.stderr
    assert not (tmp_path / "x.csv").exists()
