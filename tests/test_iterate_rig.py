"""`rig iterate` end to end through the real rig (plant process, bus, loop, log): a short
target made on the quarter-car plant, a few iterations, the error falls; joined to a plant
it did not start; bad inputs are one line."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from rig.profiles.drive import make_profile, save_drive_file
from rig.profiles.iteration import RigSession, RigSettings, responses, save_responses_rsp
from rig.profiles.rpc3 import read_rpc3, write_rpc3


@pytest.fixture(scope="module")
def quarter_target(tmp_path_factory):
    """6 s of ISO B road at 72 km/h on the quarter car, passive at 0 A: its wheel acceleration."""
    d = tmp_path_factory.mktemp("target")
    road = make_profile("iso-B", duration=6.0, seed=5, speed_mps=20.0)
    road.x[:, 1:] = 0.0
    road_path = save_drive_file(road, d / "road.rsp")
    with RigSession(RigSettings(plant="quarter", current_a=0.0)) as s:
        _, history = s.run(road_path, None)
    y = responses(history, ["WHEEL_ACCEL_FL"], road.n)
    return save_responses_rsp(d / "target.rsp", 500.0, y, ["WHEEL_ACCEL_FL"]), road_path, road.n


def _iterate(args, timeout=400):
    return subprocess.run([sys.executable, "-m", "rig.cli", "iterate", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_iteration_joined_to_a_plant_it_did_not_start_reduces_the_error(quarter_target, tmp_path):
    """The bench case: the plant runs on its own (here a `rig plant` process started apart);
    rig iterate joins its bus for the identification and every iteration and leaves it running.
    (The self-started virtual rig is exercised by the limit test below.)"""
    from rig.plant.process import PlantProcess

    target, road, n = quarter_target
    out = tmp_path / "it"
    plant = PlantProcess("quarter", "lockstep", rate=500.0).start()  # stands for a bench's plant
    try:
        r = _iterate(["--target", str(target), "--plant", "quarter", "--bus", plant.bus_spec, "--current", "0",
                      "--iterations", "3", "--tolerance", "0.1", "--ident-duration", "16", "--no-log",
                      "--reference-drive", str(road), "--json", "--out", str(out)])
        assert plant.alive() is None  # left running
    finally:
        plant.stop()
    assert r.returncode in (0, 4), r.stderr
    res = json.loads(r.stdout)  # exactly one JSON object on stdout
    assert res["bus"] == plant.bus_spec
    errs = [it["rms_error_pct"]["WHEEL_ACCEL_FL"] for it in res["iterations"]]
    assert len(errs) == 3 and res["converged"] is False
    assert errs[-1] < errs[0] and errs[-1] < 25.0
    assert "RMS error" in r.stderr  # the per-iteration table on stderr
    # each run's progress (rig.progress plain lines through a pipe: "... s (P %)", rising to 100 %)
    pct = [int(m) for m in re.findall(r"^rig iterate: .*\((\d+) %\)", r.stderr, re.M)]
    assert pct and max(pct) == 100, r.stderr
    f = read_rpc3(out / "drive_final.rsp")
    assert f.names == ["FL", "FR", "RL", "RR"] and f.units == ["m"] * 4 and f.n == n
    assert abs(f.dt - 0.002) < 1e-12 and f.data[0].tolist() == [0.0] * 4
    assert np.all(f.data[:, 1:] == 0.0)  # the quarter plant drives FL only
    for name in ("drive_final.csv", "frf.png", "iterations.png", "response_final.rsp", "result.json",
                 "identification_drive.rsp"):
        assert (out / name).exists(), name
    ident = res["identification"]
    assert ident["averages"] >= 2 and ident["resolution_hz"] <= 0.125
    assert ident["multiple_coherence"]["WHEEL_ACCEL_FL"]["median"] > 0.8
    assert res["inverse"]["rank_min"] == 1
    assert res["versus_reference"]["FL"]["rms_diff_pct"] is not None


def test_drive_over_the_limits_is_scaled_or_refused(quarter_target, tmp_path):
    target, _, _ = quarter_target
    f = read_rpc3(target)
    big = tmp_path / "big.rsp"
    write_rpc3(big, f.data * 40.0, f.dt, f.names, f.units)  # asks for far more than the posts can give
    r = _iterate(["--target", str(big), "--plant", "quarter", "--iterations", "1", "--ident-duration", "16",
                  "--on-limit", "refuse", "--no-log", "--out", str(tmp_path / "r")])
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert "drive 1 refused: profile breaks the post" in last and "Traceback" not in r.stderr


@pytest.mark.parametrize("args,expect", [
    (["--gain", "1.5"], "--gain must lie in (0, 1]"),
    (["--iterations", "0"], "--iterations must be >= 1"),
    (["--channels", "body_accel"], "has no body_accel channel"),
    (["--threshold", "2"], "--threshold must lie in (0, 1)"),
])
def test_bad_options_are_one_line(quarter_target, args, expect):
    target, _, _ = quarter_target
    r = _iterate(["--target", str(target), "--plant", "quarter", *args], timeout=120)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert expect in lines[-1] and "Traceback" not in r.stderr


def test_bad_target_files_are_one_line(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("t_s,WHEEL_SPEED_FL\n0,1\n0.002,2\n0.004,3\n")
    r = _iterate(["--target", str(p)], timeout=120)
    assert r.returncode == 1 and "is not a response signal" in r.stderr and "Traceback" not in r.stderr
    q = tmp_path / "t.rsp"
    q.write_bytes(b"\0" * 1000)
    r = _iterate(["--target", str(q)], timeout=120)
    assert r.returncode == 1 and "header record 1" in r.stderr and len(r.stderr.strip().splitlines()) == 1
