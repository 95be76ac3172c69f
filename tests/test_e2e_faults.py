"""Fault injection through the real CLI: `rig run` as a process with its own virtual plant.

Plant killed mid-run -> SAFE, one-line message, non-zero exit, readable log; kill -9 of the
controller -> readable log; SIGTERM -> orderly ramp-down and a closed log; an over-limit
profile is refused before anything starts.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from procs import gone, plant_child

from rig.logs.mcaplog import read_log
from rig.logs.report import build_report
from rig.plant.process import remove_channel

RIG = [sys.executable, "-m", "rig.cli"]
GUARD_S = 120.0  # only so a broken build fails instead of hanging; never asserted on


def start_run(tmp_path, *extra, duration: float = 20.0):
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen([*RIG, "run", "--controller", "I", "--profile", "random", "--duration", str(duration),
                             "--log", str(log), "--json", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, log


def wait_running(proc, log: Path, min_bytes: int = 60_000) -> int:
    """Wait until the run is logging; return the plant's pid."""
    end = time.monotonic() + GUARD_S
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stderr.read()
        if log.exists() and log.stat().st_size > min_bytes:
            return plant_child(proc.pid)
        time.sleep(0.05)
    raise AssertionError("run did not start logging")


def test_plant_killed_mid_run_goes_safe_with_a_clear_message(tmp_path):
    proc, log = start_run(tmp_path)
    try:
        plant = wait_running(proc, log)
        os.kill(plant, signal.SIGKILL)
        out, err = proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 3
    lines = [ln for ln in err.strip().splitlines() if "error" in ln]
    assert lines == ["rig run: error: lost plant: the plant process killed by SIGKILL"]
    assert "Traceback" not in err
    summary = json.loads(out)
    assert summary["exit_reason"] == "lost_plant" and summary["final_mode"] == "SAFE"
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "lost_plant"
    cmds = [r for _, r in data.topic("command")]
    assert cmds[-1]["mode"] == "SAFE" and cmds[-1]["drive_FL"] == 0.0 and cmds[-1]["current_FL"] == 0.5


def test_kill_9_of_the_controller_leaves_a_readable_log(tmp_path):
    proc, log = start_run(tmp_path)
    plant = None
    try:
        plant = wait_running(proc, log, min_bytes=300_000)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        if plant is not None:  # orphaned by the kill: end it ourselves
            channel = descendants_cmd_channel(plant)
            try:
                os.kill(plant, signal.SIGTERM)
            except ProcessLookupError:
                pass
            end = time.monotonic() + 10
            while not gone(plant) and time.monotonic() < end:
                time.sleep(0.05)
            if not gone(plant):
                os.kill(plant, signal.SIGKILL)
            if channel:
                remove_channel(channel)
    # the log writer process (rig.logs.writer) sees its pipe close and still writes the footer
    end = time.monotonic() + GUARD_S
    while log.read_bytes()[-8:] != b"\x89MCAP0\r\n" and time.monotonic() < end:
        time.sleep(0.05)
    data = read_log(log)
    assert data.complete and data.summary is None
    assert data.config["controller"] == "I"
    assert len(data.frames) > 3000  # ~300 kB of log
    rep = build_report(log, plots=False)
    assert rep["run_samples"] > 200 and rep["metrics"]["FL"]["body_accel_rms"] > 0.1
    assert rep["exit_reason"].startswith("unknown")


def descendants_cmd_channel(pid: int) -> str | None:
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    for a in args:
        if a.startswith(b"rigvbus:"):
            return a.decode().split(":", 1)[1]
    return None


def test_sigterm_ramps_down_and_closes_the_log(tmp_path):
    proc, log = start_run(tmp_path)
    try:
        wait_running(proc, log)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143  # 128 + SIGTERM
    summary = json.loads(out)
    assert summary["exit_reason"] == "interrupted"
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "interrupted"
    cmds = [r for _, r in data.topic("command") if r["mode"] == "SAFE"]
    drives = [abs(r["drive_FL"]) for r in cmds]
    assert len(cmds) >= 200 and drives[-1] == 0.0          # ramped to neutral over 0.5 s
    assert max(drives[-50:]) <= max(drives[:50]) + 1e-12


def test_over_limit_profile_refused_with_one_line(tmp_path):
    proc = subprocess.run([*RIG, "run", "--profile", "chapter-bump", "--log", str(tmp_path / "x.mcap")],
                          capture_output=True, text=True, timeout=GUARD_S)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rig run: error:") and "velocity" in lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_lockstep_controller_stalled_by_the_machine_drops_no_frame(tmp_path):
    """In lockstep the plant waits for the controller, so frames that waited in the bus while
    the controller was descheduled (SIGSTOP here, 0.2 s: ten times the DAQ frames' 20 ms max
    age, under the plant's 0.5 s lockstep timeout) are current, not stale: none is dropped."""
    # 8 s of drive: the three stalls come within ~1 s of the log starting; the run must still
    # be going after them (asserted), so they fell inside it
    proc, log = start_run(tmp_path, "--clock", "lockstep", duration=8.0)
    try:
        wait_running(proc, log)
        for _ in range(3):
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(0.2)
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(0.1)
        assert proc.poll() is None, "the run ended before the stalls were over"
        out, err = proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["exit_reason"] == "completed"
    assert summary["frames"]["dropped"]["total"] == 0, summary["frames"]["dropped"]
