"""The shell of `rig run` as a bench user meets it: joined to a plant it did not start, ended
by a signal in every phase, killed with kill -9, and recorded from outside.

Every process here is real: `rig plant` started on its own (as on a bench), `rig run` as a
CLI process, python-can's own logger. Wall-clock figures asserted here are bounds the design
sets (a drain bounded at 0.2 s, a plant that ends on its lifeline's EOF), with margin; they
are not speed measurements.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import descendants, gone, plant_child

from rig.bus.vbus import channel_dir
from rig.logs.mcaplog import read_log
from rig.plant.process import fresh_channel, remove_channel

ROOT = Path(__file__).resolve().parent.parent
RIG = [sys.executable, "-m", "rig.cli"]
GUARD_S = 180.0  # only so a broken build fails instead of hanging


class BenchPlant:
    """`rig plant` started on its own, as the bench's nodes are: the run joins it."""

    def __init__(self, clock: str, model: str = "quarter"):
        self.channel = fresh_channel("bench")
        self.bus = f"rigvbus:{self.channel}"
        self.proc = subprocess.Popen(RIG + ["plant", "--model", model, "--clock", clock, "--bus", self.bus],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "ready", self.proc.stderr.read()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _out, err = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _out, err = self.proc.communicate()
        remove_channel(self.channel)
        return err


@pytest.fixture(params=["realtime", "lockstep"])
def bench_plant(request):
    plant = BenchPlant(request.param)
    yield plant
    plant.close()


def timed_lines(proc) -> list[tuple[float, str]]:
    """(monotonic time read, line) of every stderr line until EOF."""
    lines = []
    for line in proc.stderr:
        lines.append((time.monotonic(), line.rstrip()))
    return lines


def test_joined_run_ends_after_its_profile_with_a_closed_log_and_leaves_the_plant(bench_plant, tmp_path):
    clock = bench_plant.proc.args[bench_plant.proc.args.index("--clock") + 1]
    log = tmp_path / "joined.mcap"
    proc = subprocess.Popen(RIG + ["run", "--bus", bench_plant.bus, "--clock", clock, "--duration", "3",
                                   "--controller", "passive", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = timed_lines(proc)
        out = proc.stdout.read()
        proc.wait(GUARD_S)
        t_exit = time.monotonic()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == 0, lines
    # the last progress line is the end of the profile; the process is gone within 1 s of it
    t_profile_end = [t for t, ln in lines if re.search(r"3\.0 / 3\.0 s", ln)]
    assert t_profile_end, lines
    assert t_exit - t_profile_end[-1] < 1.0
    assert "completed" in out
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "completed"
    summary = data.summary
    rx = sum(1 for f in data.frames if f.direction == "rx")
    tx = sum(1 for f in data.frames if f.direction == "tx")
    assert tx == summary["frames"]["sent"]["total"]
    assert rx == summary["frames"]["received"]["total"]
    assert bench_plant.alive()  # a plant the run did not start is never stopped by it


def _wait_for(proc, pattern: str) -> None:
    end = time.monotonic() + GUARD_S
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if not line:
            raise AssertionError(f"process ended before {pattern!r}")
        if re.search(pattern, line):
            return
    raise AssertionError(f"no {pattern!r}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_in_the_run_ends_it_within_2_s_with_a_readable_log(bench_plant, tmp_path, sig):
    clock = bench_plant.proc.args[bench_plant.proc.args.index("--clock") + 1]
    log = tmp_path / "sig.mcap"
    proc = subprocess.Popen(RIG + ["run", "--bus", bench_plant.bus, "--clock", clock, "--duration", "30",
                                   "--controller", "passive", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(proc, r"\d+\.\d / 30\.0 s")
        t0 = time.monotonic()
        proc.send_signal(sig)
        out, _err = proc.communicate(timeout=GUARD_S)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + sig  # 130 for SIGINT, 143 for SIGTERM
    assert elapsed < 2.0
    assert "interrupted" in out
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "interrupted"
    assert data.summary["signal"] == sig.name  # the exit code's source, not parsed from the message
    assert bench_plant.alive()


def test_signal_before_the_first_sample_ends_the_run_with_a_readable_log(tmp_path):
    """Joined to a bus with no plant on it: the loop waits for a first sample; SIGTERM there
    ends the run at once with a closed log (no plant of ours to stop)."""
    channel = fresh_channel("empty")
    log = tmp_path / "nobody.mcap"
    proc = subprocess.Popen(RIG + ["run", "--bus", f"rigvbus:{channel}", "--duration", "3", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(proc, r"running")
        time.sleep(0.3)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=GUARD_S)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        remove_channel(channel)
    assert proc.returncode == 143, err
    assert elapsed < 2.0
    assert "Traceback" not in err
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "interrupted"


def test_sigterm_while_the_plant_starts_leaves_nothing_behind(tmp_path):
    """SIGTERM before the loop exists (the virtual plant is starting): exit 143, one line,
    the plant ended, its channel removed, no log written."""
    channel = fresh_channel("start")
    log = tmp_path / "early.mcap"
    proc = subprocess.Popen(RIG + ["run", "--channel", channel, "--duration", "3", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant = None
    try:
        _wait_for(proc, r"starting virtual plant")
        end = time.monotonic() + GUARD_S
        while plant is None and time.monotonic() < end:
            plant = next((p for p, cmd in descendants(proc.pid).items()
                          if "rig.plant.process plant" in cmd), None)
            time.sleep(0.01)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=GUARD_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "rig run: interrupted"
    end = time.monotonic() + 5
    while not gone(plant) and time.monotonic() < end:
        time.sleep(0.01)
    assert gone(plant)
    assert not channel_dir(channel).exists()
    assert not log.exists()


@pytest.mark.parametrize(("command", "clock"), [("run", "lockstep"), ("run", "realtime"),
                                                ("identify-lag", "realtime")])
def test_kill_9_ends_the_plant_within_1_s_and_removes_the_channel(tmp_path, command, clock):
    """kill -9 of `rig run` or of an identification command: the plant it started ends
    within 1 s (its stdin lifeline) and the channel directory goes with it."""
    channel = fresh_channel("k9")
    argv = (["run", "--duration", "60", "--log", str(tmp_path / "k9.mcap")] if command == "run"
            else [command, "--out", str(tmp_path / "out"), "--no-plots"])
    proc = subprocess.Popen(RIG + [*argv, "--channel", channel, "--clock", clock],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    plant = None
    try:
        _wait_for(proc, r"\d+\.\d / \d+\.\d s")  # its first progress line: under way
        plant = plant_child(proc.pid)
        assert channel_dir(channel).exists()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(GUARD_S)
        t0 = time.monotonic()
        while not gone(plant) and time.monotonic() - t0 < 10:
            time.sleep(0.005)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        if plant is not None and not gone(plant):
            os.kill(plant, signal.SIGKILL)
    assert elapsed < 1.0
    end = time.monotonic() + 2
    while channel_dir(channel).exists() and time.monotonic() < end:
        time.sleep(0.01)
    left = channel_dir(channel).exists()
    remove_channel(channel)
    assert not left


def test_plant_config_error_is_the_plants_own_line(tmp_path):
    """A bad plant config: always the plant's own one-line error, exit 1 (never "lost
    plant", exit 3): PlantProcess.start waits for the exit and its stderr."""
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[quarter]\nm2 = -5\n")
    for _ in range(3):  # the race was intermittent
        proc = subprocess.run(RIG + ["run", "--plant-config", str(cfg), "--duration", "1", "--no-log"],
                              capture_output=True, text=True, timeout=GUARD_S)
        assert proc.returncode == 1, proc.stderr
        lines = [ln for ln in proc.stderr.strip().splitlines() if not ln.startswith("rig run: starting")]
        assert len(lines) == 1 and lines[0].startswith("rig run: error: virtual plant exited with code 1: "), lines
        assert "m2" in lines[0] and "lost plant" not in lines[0]


def readme_block(marker: str) -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(rf"<!-- {marker} -->\n```sh\n(.*?)```", text, re.S)
    assert m, f"README has no {marker} block"
    return m.group(1)


def test_readme_recording_example_records_every_frame_of_the_run(tmp_path):
    """The README's recording example, run as written (in a scratch directory with the
    project's .venv linked in): python-can's logger holds every frame the run reports sent
    and received, and the same frames as the run's own log."""
    script = readme_block("recording-example")
    (tmp_path / ".venv").symlink_to(Path(sys.prefix))
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=GUARD_S)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "out" / "rec.json").read_text())
    assert summary["exit_reason"] == "completed"
    logged = []
    import can

    with can.LogReader(str(tmp_path / "out" / "rec.asc")) as reader:
        for msg in reader:
            if not msg.is_error_frame:
                logged.append((msg.arbitration_id, bytes(msg.data)))
    frames = summary["frames"]
    assert len(logged) == frames["sent"]["total"] + frames["received"]["total"] + frames["discarded_at_start"]
    own = read_log(tmp_path / summary["log"])
    mine = sorted((f.arbitration_id, f.data) for f in own.frames)
    assert sorted(logged) == mine


def test_a_legal_profile_exactly_at_the_stroke_does_not_trip(tmp_path):
    """Issue 13 point 7: the loop's displacement limit sits above the stroke with a margin
    (rig.loop.run.POST_DISP_MARGIN_M), so a drive that holds every post at exactly +100 mm (the
    stroke) plays to the end on a noisy post sensor."""
    import numpy as np

    from rig.loop.run import POST_DISP_LIMIT_M
    from rig.profiles.drive import DriveProfile, PostLimits, check_limits, save_csv

    rate = 500.0
    stroke = PostLimits().stroke_m
    assert POST_DISP_LIMIT_M > stroke
    t = np.arange(int(4.0 * rate) + 1) / rate
    up = 0.5 - 0.5 * np.cos(np.pi * np.clip(t / 1.0, 0, 1))          # 0 -> 1 over 1 s
    down = 0.5 - 0.5 * np.cos(np.pi * np.clip((4.0 - t) / 1.0, 0, 1))  # 1 -> 0 over the last 1 s
    x = stroke * np.minimum(up, down)
    prof = DriveProfile(rate, np.column_stack([x] * 4))
    assert float(np.max(np.abs(prof.x))) == stroke
    check_limits(prof)
    path = save_csv(prof, tmp_path / "at_stroke.csv")
    log = tmp_path / "at_stroke.mcap"
    proc = subprocess.run(RIG + ["run", "--controller", "passive", "--profile", str(path), "--log", str(log),
                                 "--json"], capture_output=True, text=True, timeout=GUARD_S)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["exit_reason"] == "completed"
    measured = max(r["POST_DISP_FL"] for _, r in read_log(log).topic("sample"))
    assert measured >= stroke - 0.5e-3  # the post did reach the stroke (and the noise went past it)


def _limit_file_size(limit: int):
    import resource

    def preexec():  # a disk that fills: writes past `limit` bytes fail with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def test_a_log_write_error_mid_run_is_a_trip_with_everything_released(tmp_path):
    """Issue 13 point 2: the log's disk fills mid-run (RLIMIT_FSIZE, as a full disk: EFBIG on
    write). The run trips (SAFE, ramp-down), ends with one line and exit 3, its plant ends and
    its channel goes, and what was logged before the error stays readable."""
    channel = fresh_channel("full")
    log = tmp_path / "full.mcap"
    proc = subprocess.run(RIG + ["run", "--channel", channel, "--duration", "20", "--log", str(log), "--json"],
                          capture_output=True, text=True, timeout=GUARD_S, preexec_fn=_limit_file_size(3_000_000))
    errors = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(errors) == 1 and errors[0].startswith("rig run: error: log write error: cannot write log"), errors
    s = json.loads(proc.stdout)
    assert s["exit_reason"] == "log_error" and s["final_mode"] == "SAFE"
    assert s["plant_process"]["exit_code"] == 0
    assert not channel_dir(channel).exists()
    data = read_log(log)  # footer-less, cut where the disk filled: still readable
    assert not data.complete and len(data.frames) > 1000
    assert data.config["controller"] == "I"


def test_a_bus_send_error_is_a_trip(tmp_path):
    """A bus whose sends fail from sample 300 on (--inject txfail:300): SAFE, one line, exit 3,
    a closed log that says why."""
    log = tmp_path / "tx.mcap"
    proc = subprocess.run(RIG + ["run", "--duration", "3", "--inject", "txfail:300", "--log", str(log)],
                          capture_output=True, text=True, timeout=GUARD_S)
    errors = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert proc.returncode == 3, proc.stderr
    assert len(errors) == 1 and errors[0].startswith("rig run: error: bus send error: cannot send"), errors
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "bus_error"
    assert any(r.get("reason") == "bus_error" for _, r in data.topic("event"))


def test_a_failed_run_never_replaces_an_existing_log(tmp_path):
    log = tmp_path / "keep.mcap"
    log.write_bytes(b"the log of an earlier run")
    proc = subprocess.run(RIG + ["run", "--duration", "3", "--inject", "txfail:300", "--log", str(log)],
                          capture_output=True, text=True, timeout=GUARD_S)
    assert proc.returncode == 3
    assert log.read_bytes() == b"the log of an earlier run"
    failed = tmp_path / "keep.failed.mcap"
    assert read_log(failed).summary["exit_reason"] == "bus_error"
    assert str(failed) in proc.stderr.splitlines()[-1]
    # refused before the start: the existing log is untouched and nothing else is written
    proc = subprocess.run(RIG + ["run", "--rate", "1e6", "--log", str(log)], capture_output=True, text=True,
                          timeout=GUARD_S)
    assert proc.returncode == 1 and log.read_bytes() == b"the log of an earlier run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.failed.mcap", "keep.mcap"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_identification_ended_by_a_signal_leaves_no_plant(tmp_path, sig):
    """`rig identify-lag` with its own virtual bench: SIGTERM ends it (exit 143, its raw log
    closed and readable); kill -9 ends it too, and in both cases the bench plant it started
    ends within 1 s and its channel is removed (the same lifeline as rig run's)."""
    channel = fresh_channel("idk")
    log = tmp_path / "lag.mcap"
    proc = subprocess.Popen(RIG + ["identify-lag", "--channel", channel, "--log", str(log), "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    plant = None
    try:
        _wait_for(proc, r"\(\d+ %\)")
        plant = plant_child(proc.pid)
        proc.send_signal(sig)
        proc.wait(GUARD_S)
        t0 = time.monotonic()
        while not gone(plant) and time.monotonic() - t0 < 10:
            time.sleep(0.005)
        elapsed = time.monotonic() - t0
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        if plant is not None and not gone(plant):
            os.kill(plant, signal.SIGKILL)
    assert elapsed < 1.0
    end = time.monotonic() + 2
    while channel_dir(channel).exists() and time.monotonic() < end:
        time.sleep(0.01)
    assert not channel_dir(channel).exists()
    remove_channel(channel)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, err  # the identification commands exit 128 + SIGTERM
        assert "Traceback" not in err
        data = read_log(log)
        assert data.complete and len(data.frames) > 100
