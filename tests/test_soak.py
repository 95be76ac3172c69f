"""scripts/soak.py (issue 13 point 6): a real-time run with the plant beside the loop; every
frame the plant sent after the loop's bus joined is counted by the loop and logged. The
figures (latency, misses, RSS, log size, read-back time) are printed by the script, not
asserted here (no timed assertions); CI runs the 60 s version."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SOAK = Path(__file__).resolve().parent.parent / "scripts" / "soak.py"


def soak(duration: float) -> dict:
    proc = subprocess.run([sys.executable, str(SOAK), "--duration", str(duration), "--json"],
                          capture_output=True, text=True, timeout=duration * 4 + 180)
    assert proc.stdout.strip(), proc.stderr
    out = json.loads(proc.stdout)
    assert proc.returncode == 0, out
    return out


def check(out: dict) -> None:
    assert out["plant_frames_sent"] > 0
    assert out["lost_after_join"] == 0
    assert out["log_missing_rx"] == 0
    assert out["rx_frames_logged"] == out["frames_received"]
    assert out["samples"] > 0 and out["latency_us"]["n"] > 0


def test_short_soak_loses_no_frame():
    check(soak(4))


@pytest.mark.slow
def test_soak_60_s_loses_no_frame_after_join():
    out = soak(60)
    check(out)
    # the whole minute: the plant's first full garbage collection (~26 s in) once stalled it
    # past the loop's sensor timeout on a quiet machine (rig.plant.node freezes the heap now)
    assert out["exit_reason"] == "completed", out["message"]
