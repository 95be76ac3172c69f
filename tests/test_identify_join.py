"""Bench identification joined to a plant it did not start (issue 12, points 1, 3, 4, 7).

`rig plant --model bench` runs as its own process (the bench user's terminal); the
identification commands join its bus with --bus, back to back with nothing in between, and
must each end within 1 s of the end of their test with a closed log, never stop the plant,
re-arm a shaker the previous test left in HOLD, stop within 2 s on SIGTERM/SIGINT, and
refuse a record where the rod never moved. Times are checked from the command's own log
(the session clock), not against the speed of the machine.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controllers.identification import LAG_FIGURES, expected_step_times
from controllers.params import BinghamParams, LagParams
from rig.logs.mcaplog import read_log
from rig.wire.codec import Codec

ROOT = Path(__file__).resolve().parent.parent
BENCH_TOML = ROOT / "configs" / "bench.toml"
# a short lag test: 6 mm strokes at 4 mm/s, 0.3 s holds (9 s of bench time per run)
SHORT_LAG = ("--repeats", "1", "--amplitude", "0.006", "--hold", "0.3", "--no-plots")
SHORT_DAMPER = ("--cycles", "1", "--no-plots")
LABELS = {"0-0.5A", "0-1.0A", "0-1.5A", "0-2.0A", "0.5-0A", "1.0-0A", "1.5-0A", "2.0-0A"}


class BenchPlant:
    """`rig plant --model bench` as its own process on a fresh channel; ended by the test."""

    def __init__(self, clock: str, config: Path = BENCH_TOML, name: str = "join"):
        self.channel = f"{name}-{clock}-{os.getpid()}-{time.monotonic_ns() % 10**9}"
        self.bus = f"rigvbus:{self.channel}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.cli", "plant", "--model", "bench", "--clock", clock, "--config", str(config),
             "--bus", self.bus], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.strip() == "ready", self.proc.stderr.read()

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        from rig.plant.process import remove_channel

        remove_channel(self.channel)
        return err


@pytest.fixture
def plant_factory():
    plants = []

    def make(clock: str, **kw) -> BenchPlant:
        plants.append(BenchPlant(clock, **kw))
        return plants[-1]

    yield make
    for p in plants:
        p.stop()


def rig(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=timeout)


def log_summary(path: Path) -> tuple[dict, float, dict[str, int]]:
    """(summary record, its log time [s], raw frames by direction) of a closed log."""
    data = read_log(path)
    assert data.complete, "the log has no footer"
    summary = data.summary
    assert summary is not None, "no summary record"
    t_summary = max(t for t, rec in data.topic("run") if rec.get("kind") == "summary")
    dirs: dict[str, int] = {}
    for frame in data.frames:
        dirs[frame.direction] = dirs.get(frame.direction, 0) + 1
    return summary, t_summary, dirs


def assert_ended_cleanly(log: Path, plant: BenchPlant) -> dict:
    summary, t_summary, dirs = log_summary(log)
    assert summary["completed"] is True
    # the log closed within 1 s of the test's last sample (session clock)
    assert 0.0 <= t_summary - summary["last_sample_s"] <= 1.0, (t_summary, summary["last_sample_s"])
    # every frame the session sent and read is in the log
    assert dirs.get("tx", 0) == summary["frames_sent"] and dirs.get("rx", 0) == summary["frames_received"]
    assert plant.running(), "the command stopped a plant it did not start"
    return summary


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_identification_back_to_back_on_a_running_bench(clock, plant_factory, tmp_path):
    """identify-lag, identify-damper, identify-lag again, nothing in between, on one plant:
    each exits 0 with a closed log within 1 s of its test's end, and the plant runs on. The
    second and third tests find the shaker in HOLD (the last one stopped driving it) and
    re-arm it; their rod moves and their figures are those of the first."""
    plant = plant_factory(clock)
    runs = [("identify-lag", SHORT_LAG), ("identify-damper", SHORT_DAMPER), ("identify-lag", SHORT_LAG)]
    results = []
    for k, (command, extra) in enumerate(runs):
        out = tmp_path / f"run{k}"
        proc = rig(command, "--bus", plant.bus, "--json", "--out", str(out), *extra)
        assert proc.returncode == 0, proc.stderr
        assert "Traceback" not in proc.stderr
        result = json.loads(proc.stdout)
        summary = assert_ended_cleanly(Path(result["log"]), plant)
        assert summary["records"] >= 1
        results.append(result)
    first, damper, third = results
    for result in (first, third):
        assert set(result["transitions"]) == LABELS
        assert result["excluded_steps"]["count"] >= 0 and "reasons" in result["excluded_steps"]
    # the third test measured the same damper as the first (it re-armed and the rod moved)
    for label in LABELS:
        assert third["transitions"][label]["t63"]["mean"] == pytest.approx(first["transitions"][label]["t63"]["mean"],
                                                                          abs=1e-3), label
    assert damper["cs"] == pytest.approx(400.0, rel=0.1) and damper["a3"] == pytest.approx(120.0, rel=0.1)
    assert damper["i_min"] == 0.0 and damper["i_max"] == 2.0
    assert plant.running()
    plant.stop()


def test_sigterm_and_sigint_stop_within_2_s_with_a_readable_log(plant_factory, tmp_path):
    plant = plant_factory("realtime")
    for sig, code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        out = tmp_path / sig.name
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "identify-lag", "--bus", plant.bus, "--out", str(out),
                                 *SHORT_LAG], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # wait until the test is under way (its first progress line), then signal
        for line in proc.stderr:
            if "%" in line and "identify-lag:" in line:
                break
        time.sleep(0.5)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == code, err
        assert f"stopped by {sig.name}" in err and "Traceback" not in err
        summary, t_summary, dirs = log_summary(out / "identify-lag.mcap")
        assert summary["completed"] is False and summary["stopped_by"] == sig.name
        assert 0.0 <= t_summary - summary["signal_s"] <= 2.0
        assert dirs.get("tx", 0) == summary["frames_sent"]
        assert plant.running()
    # and the bench takes the next test at once
    proc = rig("identify-damper", "--bus", plant.bus, "--json", "--out", str(tmp_path / "after"), *SHORT_DAMPER)
    assert proc.returncode == 0, proc.stderr


def test_a_rod_that_never_moves_is_refused_with_its_cause(plant_factory, tmp_path):
    """A tester whose actuator barely follows its setpoint (a 0.001 Hz servo): no lag is
    fitted to a standing rod; the line says so."""
    config = tmp_path / "stuck.toml"
    config.write_text(BENCH_TOML.read_text() + "\n[posts]\nbandwidth_hz = 0.001\n")
    plant = plant_factory("lockstep", config=config)
    proc = rig("identify-lag", "--bus", plant.bus, "--out", str(tmp_path / "o"), *SHORT_LAG)
    assert proc.returncode == 1
    assert "the rod never moved" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stdout == ""
    assert plant.running()


# One bench config the tests do not otherwise use, identified over the real-time bus with a
# CPU-bound process beside the plant (the three-config sweep: scripts/bench_identify.py).
RT_LAG = LagParams(0.005, 0.009, 0.016, 0.024)
RT_DAMPER = BinghamParams(cs=500.0, a1=-150.0, a2=1400.0, a3=100.0, i_min=0.0, i_max=2.0)  # concave


def test_realtime_identification_beside_a_cpu_hog_within_half_a_ms(plant_factory, tmp_path):
    config = tmp_path / "rt.toml"
    config.write_text(
        "[plant]\nmodel = \"bench\"\n[lag]\n"
        f"dead_time_rise = {RT_LAG.dead_time_rise}\ntime_constant_rise = {RT_LAG.time_constant_rise}\n"
        f"dead_time_fall = {RT_LAG.dead_time_fall}\ntime_constant_fall = {RT_LAG.time_constant_fall}\n"
        f"[damper]\ncs = {RT_DAMPER.cs}\na1 = {RT_DAMPER.a1}\na2 = {RT_DAMPER.a2}\na3 = {RT_DAMPER.a3}\n")
    plant = plant_factory("realtime", config=config)
    hog = subprocess.Popen([sys.executable, "-c", "while 1: pass"])
    try:
        proc = rig("identify-lag", "--bus", plant.bus, "--json", "--out", str(tmp_path / "o"), "--repeats", "1",
                   "--amplitude", "0.008", "--hold", "0.3", "--no-plots")
    finally:
        hog.kill()
        hog.wait()
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert set(result["transitions"]) == LABELS
    excluded = result["excluded_steps"]
    assert excluded["count"] == len(excluded["steps"]) <= sum(excluded["reasons"].values())
    print(f"excluded steps: {excluded['count']} {excluded['reasons']}, repeat rounds {excluded['repeat_rounds']}, "
          f"plant late samples {result['timing']['late_samples']}, overruns {result['timing']['overruns']}")
    for label, row in result["transitions"].items():
        i0, i1 = (float(x) for x in label[:-1].split("-"))
        want = expected_step_times(RT_LAG, RT_DAMPER, i0, i1)
        want["dead_time"] = RT_LAG.dead_time_rise if i1 > i0 else RT_LAG.dead_time_fall
        want["time_constant"] = RT_LAG.time_constant_rise if i1 > i0 else RT_LAG.time_constant_fall
        for fig in LAG_FIGURES:
            assert row[fig]["mean"] == pytest.approx(want[fig], abs=5e-4), (label, fig)
    assert plant.running()


def test_identified_damper_feeds_rig_run_and_the_plant_config(tmp_path):
    """damper.json (with its current range) is taken by `rig run --damper FILE` and by a plant
    config's [damper] file key, as lag.json is by --lag-file."""
    out = tmp_path / "ident"
    proc = rig("identify-damper", "--json", "--out", str(out), *SHORT_DAMPER)
    assert proc.returncode == 0, proc.stderr
    damper_file = out / "damper.json"
    saved = json.loads(damper_file.read_text())
    assert saved["kind"] == "rig.bench.identify-damper" and (saved["i_min"], saved["i_max"]) == (0.0, 2.0)
    from rig.loop.control import build_controls
    from rig.plant.settings import load_settings

    controls = build_controls("I", damper=str(damper_file))
    assert controls[0].damper.a2 == pytest.approx(saved["a2"]) and controls[0].damper.i_max == 2.0
    plant_cfg = tmp_path / "plant.toml"
    plant_cfg.write_text('[damper]\nfile = "ident/damper.json"\n')
    settings = load_settings(plant_cfg)
    assert settings.damper.cs == pytest.approx(saved["cs"]) and settings.damper.a1 == pytest.approx(saved["a1"])
    run = rig("run", "--controller", "I", "--duration", "2", "--no-log", "--json", "--damper", str(damper_file),
              "--plant-config", str(plant_cfg))
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["exit_reason"] == "completed"
    # not a damper result: one line, exit 1
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "rig.bench.identify-lag"}')
    run = rig("run", "--duration", "2", "--no-log", "--damper", str(bad))
    assert run.returncode == 1 and "not a `rig identify-damper` result" in run.stderr and "Traceback" not in run.stderr
    plant_cfg.write_text(f'[damper]\nfile = "{bad}"\n')
    run = rig("run", "--duration", "2", "--no-log", "--plant-config", str(plant_cfg))
    assert run.returncode != 0 and "damper.file" in run.stderr and "Traceback" not in run.stderr


def test_plant_timing_report_names_the_late_samples():
    """The plant's DAQ_TIMING frames, read as `rig identify-lag` reads them, name the samples
    the controller did not answer in time: single ones exactly, a burst as its span."""
    from rig.bench.identify import BenchRecord
    from rig.plant.node import PlantRunner
    from rig.plant.settings import build_settings
    from rig.plant.sim import Plant

    codec = Codec()
    skip = {120, 260, 261, 262, 263, 400, 470}  # one report (100 ms) holds 400, another 470

    class Bus:
        def __init__(self):
            self.queue, self.n, self.timing = [], 0, []

        def send(self, msg):
            name = codec.name_of(msg.arbitration_id)
            if name == "BENCH_FORCE":
                n = self.n
                self.n += 1
                self.queue += [codec.encode("RIG_HEARTBEAT", {"MODE": "RUN"}),
                               codec.encode("RIG_DRIVE_CMD", {"POST_SETPOINT_FL": 0.0})]
                if n not in skip:
                    self.queue.append(codec.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 1.0,
                                                                      "SAMPLE_ECHO": n % 16}))
            elif name == "DAQ_TIMING":
                self.timing.append((self.n - 1, codec.message("DAQ_TIMING").decode(msg.data)))

        def send_many(self, msgs):
            for m in msgs:
                self.send(m)

        def recv(self, timeout=None):
            return self.queue.pop(0) if self.queue else None

    bus = Bus()
    runner = PlantRunner(Plant(build_settings({"plant": {"model": "bench"}})), bus, Codec(), "lockstep",
                         lockstep_timeout_s=1e-4, max_samples=560)
    runner.seen_heartbeat = True
    runner.run_lockstep()
    assert runner.late_samples == len(skip)
    record = BenchRecord(500.0, *(np.zeros(560) for _ in range(4)), timing=bus.timing)
    known, spans, total, _ = record.late_samples()
    assert total == len(skip)
    assert {120, 400, 470} <= known and (260, 263) in spans
    assert all(k in known or any(a <= k <= b for a, b in spans) for k in skip)
    assert not any(a <= k <= b for a, b in spans for k in (119, 121, 259, 264, 401))
