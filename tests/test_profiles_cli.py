"""`rig profile` and `rig design road` from the command line: outputs, files, exit codes."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rig.cli import main
from rig.profiles.drive import load_csv


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_profile_writes_csv_and_png_and_prints_one_line(tmp_path, capsys):
    csv_path = tmp_path / "r.csv"
    rc, out, _ = _run(capsys, "profile", "random", "--duration", "10", "--out", str(csv_path), "--seed", "2")
    assert rc == 0
    lines = out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("random 10.00 s @ 500 Hz: FL 10.0 mm") and lines[0].endswith("[ok]")
    png = tmp_path / "r.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = load_csv(csv_path)
    assert p.n == 5001 and np.abs(p.x).max() == pytest.approx(0.01)


def test_profile_json_and_check_only_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, _ = _run(capsys, "profile", "bump", "--check-only", "--json", "--speed", "8")
    assert rc == 0
    r = json.loads(out)
    assert r["check"] == "ok" and r["profile"] == "bump"
    # 8 km/h: pi h u / l = pi 0.05 2.22 / 0.5 = 0.698 m/s
    assert r["peaks"]["RR"]["vel_mps"] == pytest.approx(0.698, rel=0.01)
    assert list(tmp_path.iterdir()) == []


def test_chapter_bump_refused_on_the_cli(capsys):
    rc, out, err = _run(capsys, "profile", "chapter-bump", "--check-only")
    assert rc == 1 and out == ""
    assert err.count("\n") == 1
    assert err.startswith("rig profile: error: profile breaks the post velocity limit 1.5 m/s at t=")


def test_over_limit_written_only_with_no_check(tmp_path, capsys):
    rc, out, _ = _run(capsys, "profile", "chapter-bump", "--no-check", "--out", str(tmp_path / "s.csv"))
    assert rc == 0 and "REFUSED: profile breaks the post velocity limit" in out
    assert (tmp_path / "s.csv").exists()
    # ... and the written file is refused when loaded for a run
    rc, _, err = _run(capsys, "profile", str(tmp_path / "s.csv"), "--check-only")
    assert rc == 1 and "velocity limit" in err


@pytest.mark.parametrize("argv,match", [
    (["profile", "nosuch", "--check-only"], "unknown profile 'nosuch'"),
    (["profile", "random", "--speed", "30", "--check-only"], "--speed does not apply to profile random"),
    (["profile", "random", "--duration", "0", "--check-only"], "duration must be positive"),
    (["profile", "bump", "--stroke", "0.5", "--check-only"], "DBC setpoint range"),
    (["profile", "iso-B", "--coherence", "2", "--check-only"], "coherence must be in"),
    (["profile", "random", "--max-velocity", "0.5", "--check-only"], "velocity limit 0.5 m/s"),
    (["design", "road", "--grade", "Q"], "unknown road grade"),
    (["design", "road", "--speed", "0"], "--speed must be a positive"),
    (["design", "road", "--rate", "50"], "below 2.2 x the top road frequency"),
])
def test_user_errors_are_one_line_exit_1(capsys, argv, match):
    rc, _, err = _run(capsys, *argv)
    assert rc == 1
    assert match in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_args_in_a_real_process_no_traceback():
    for argv, code in ((["profile", "random", "--rate", "abc"], 2), (["profile", "iso-Z", "--check-only"], 1)):
        r = subprocess.run([sys.executable, "-m", "rig.cli", *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == code, r.stderr
        assert "Traceback" not in r.stderr
        assert r.stderr.strip().splitlines()[-1].startswith("rig profile: error:")


def test_design_road_json(tmp_path, capsys):
    rc, out, err = _run(capsys, "design", "road", "--grade", "B", "--speed", "20", "--json", "--seed", "3",
                        "--out", str(tmp_path))
    assert rc == 0
    r = json.loads(out)
    assert r["grade"] == "B" and r["speed_mps"] == 20.0 and r["seed"] == 3
    assert r["rms_table_m"] == pytest.approx(7.61e-3)
    assert r["rms_m"] == pytest.approx(7.61e-3, rel=1e-3)
    assert r["psd_fit_error_db"] <= r["tolerance_db"]["mean_abs_db"]
    assert all(g["pass"] for g in r["generators"])
    assert "road: filtered_white_noise" in err  # progress on stderr
    assert (tmp_path / "road_psd_B.png").read_bytes()[:4] == b"\x89PNG"
    # reproducible
    rc, out2, _ = _run(capsys, "design", "road", "--grade", "B", "--speed", "20", "--json", "--seed", "3")
    r2 = json.loads(out2)
    assert [g["rms_m"] for g in r2["generators"]] == [g["rms_m"] for g in r["generators"]]
