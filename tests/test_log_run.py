"""Logs of real `rig run`s: simulated time in lockstep, zstd size, units on every decoded
field, and kill -9: the log stays readable (`rig report`), and `rig log repair` gives a file
the stock mcap reader reads with its defaults, also when the writer died with the run."""
from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rig.logs.mcaplog import read_log, repair
from rig.loop.run import RunConfig, execute

RIG = [sys.executable, "-m", "rig.cli"]


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("lock") / "run.mcap"
    summary = execute(RunConfig(controller="I", profile="random", duration=2.0, log=str(log)))
    assert summary["exit_reason"] == "completed"
    return log, summary


def test_lockstep_log_time_is_simulated_time(lockstep_log):
    log, summary = lockstep_log
    data = read_log(log)
    samples = data.topic("sample")
    n = len(samples)
    assert n == summary["samples"]
    t = [ts for ts, _ in samples]
    # one sample period apart in log time, whatever the wall clock did
    steps = {round(b - a, 6) for a, b in itertools.pairwise(t)}
    assert steps == {0.002}
    wall = [r["wall_time"] for _, r in samples]
    assert wall == sorted(wall) and wall[-1] - wall[0] > 0
    # frames of a sample are logged at its simulated time; commands at the same time
    by_time = {round(ts, 6) for ts, _ in data.topic("command")}
    assert {round(x, 6) for x in t} <= by_time
    # MCAP publish_time keeps the wall clock
    with open(log, "rb") as f:
        msgs = [m for _s, c, m in make_reader(f).iter_messages(topics=["/rig/sample"])]
    assert msgs[-1].publish_time == pytest.approx(wall[-1] * 1e9, abs=2e3)
    assert msgs[-1].log_time - msgs[0].log_time == pytest.approx((n - 1) * 2e6, abs=10)


def test_log_is_zstd_and_at_least_4x_smaller_than_uncompressed(lockstep_log, tmp_path):
    log, _ = lockstep_log
    plain = tmp_path / "plain.mcap"
    repair(log, plain, compression="none")
    # the log before this change also wrote hex text (16 hex digits for 8 bytes, not 12)
    assert plain.stat().st_size >= 4 * log.stat().st_size
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}


def test_every_decoded_field_has_a_unit(lockstep_log):
    log, _ = lockstep_log
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    physical = ("ACCEL", "DEFLECTION", "POST_DISP", "TYRE_LOAD", "COIL_CURRENT", "current_",
                "drive_", "body_", "deflection", "latency", "wall_time")
    seen = 0
    for ch in summary.channels.values():
        props = json.loads(summary.schemas[ch.schema_id].data)["properties"]
        for key, prop in props.items():
            assert prop["description"].endswith("]"), (ch.topic, key)
            if any(p in key for p in physical) or (ch.topic == "/rig/force" and key in ("FL", "FR", "RL", "RR")):
                assert prop.get("unit") in ("m", "m/s", "m/s^2", "N", "A", "s"), (ch.topic, key)
                seen += 1
    assert seen >= 40


def _wait_for(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.1)
    return False


def _start_run(log: Path) -> subprocess.Popen:
    proc = subprocess.Popen([*RIG, "run", "--duration", "120", "--log", str(log)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    # running: the log holds a few chunks of the RUN
    assert _wait_for(lambda: log.exists() and log.stat().st_size > 200_000, 120)
    return proc


def _end_session(proc: subprocess.Popen) -> None:
    """End whatever is left of the run's session (its plant, its writer): processes this test started."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


@pytest.mark.parametrize("whole_group", [False, True], ids=["rig-run", "rig-run-and-writer"])
def test_kill_9_of_rig_run_leaves_a_log_report_reads_and_repair_completes(tmp_path, whole_group):
    log = tmp_path / "killed.mcap"
    proc = _start_run(log)
    try:
        if whole_group:  # the run, its log writer and plant at once (a power cut, an OOM kill)
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if not whole_group:  # the writer sees its pipe close and still writes the footer
            assert _wait_for(lambda: log.read_bytes()[-8:] == b"\x89MCAP0\r\n", 30)
        data = read_log(log)
        assert data.complete is not whole_group
        assert data.summary is None and len(data.topic("sample")) > 100
        rep = subprocess.run([*RIG, "report", str(log), "--no-plots", "--json"],
                             capture_output=True, text=True, timeout=120)
        assert rep.returncode == 0, rep.stderr
        assert json.loads(rep.stdout)["frames_logged"] == len(data.frames)
        out = tmp_path / "repaired.mcap"
        fix = subprocess.run([*RIG, "log", "repair", str(log), "--out", str(out)],
                             capture_output=True, text=True, timeout=120)
        assert fix.returncode == 0, fix.stderr
        with open(out, "rb") as f:  # the stock reader, its defaults
            topics = [c.topic for _s, c, _m in make_reader(f).iter_messages()]
        assert topics.count(data.raw_topic) == len(data.frames)
        assert topics.count("/rig/sample") == len(data.topic("sample"))
    finally:
        _end_session(proc)


def _writer_of(pid: int) -> int | None:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat[stat.rfind(")") + 2:].split()[1]) == pid and b"rig.logs.writer" in cmd:
            return int(entry.name)
    return None


def test_a_writer_that_dies_mid_run_is_a_log_error_trip(tmp_path):
    """The writer process killed (as a disk error ends it): the loop's next pipe write fails,
    the run trips with `log_error` (ramp-down, exit 3), and what was written stays readable."""
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen([*RIG, "run", "--duration", "120", "--log", str(log), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert _wait_for(lambda: log.exists() and log.stat().st_size > 100_000, 120)
        writer = _writer_of(proc.pid)
        assert writer is not None
        os.kill(writer, signal.SIGKILL)
        out, err = proc.communicate(timeout=120)
    finally:
        _end_session(proc)
    assert proc.returncode == 3, err
    summary = json.loads(out)
    assert summary["exit_reason"] == "log_error" and summary["final_mode"] in ("SAFE", "IDLE")
    data = read_log(log)
    assert len(data.topic("sample")) > 100
