"""`rig plant` as a separate process, driven only over the bus with the DBC codec (issue 3,
"How it is judged"). Each test starts its own plant on its own channel and ends it."""
from __future__ import annotations

import itertools
import math
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from scipy import signal as sps

from rig import CORNERS
from rig.bus import open_bus
from rig.wire.codec import Codec

DT = 0.002
RIG_RUN, RIG_IDLE, RIG_ESTOP = 2, 0, 4


class PlantProc:
    """A `rig plant` child: waits for `ready`, ends it with SIGTERM, keeps its stderr."""

    def __init__(self, spec: str, *args: str, config: str | None = None):
        cmd = [sys.executable, "-m", "rig.cli", "plant", "--bus", spec, *args]
        if config:
            cmd += ["--config", config]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.ready = threading.Event()
        self.stdout: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        if not self.ready.wait(60) or self.proc.poll() is not None:
            self.stop()
            raise AssertionError(f"plant did not start: {self.stderr}")
        self.stderr = ""
        self.returncode = None

    def _read(self):
        for line in self.proc.stdout:
            self.stdout.append(line.strip())
            if line.strip() == "ready":
                self.ready.set()
        self.ready.set()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, self.stderr = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, self.stderr = self.proc.communicate()
        self.returncode = self.proc.returncode
        print(f"plant exit {self.returncode}; stderr:\n{self.stderr}")  # shown when a test fails
        return self.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


class Controller:
    """Minimal lockstep controller: reads one sample, answers it."""

    def __init__(self, spec: str):
        self.bus = open_bus(spec)
        self.codec = Codec()
        self.last = self.codec.frame_id("DAQ_ACCEL_BODY")
        self.status: dict[str, dict] = {}
        self.status_log: list[tuple[int, str, dict]] = []
        self.n = 0

    def close(self):
        self.bus.shutdown()

    def heartbeat(self, mode=RIG_RUN):
        self.bus.send(self.codec.encode("RIG_HEARTBEAT", {"MODE": mode}))

    def sample(self, last_name="DAQ_ACCEL_BODY", timeout=10.0) -> dict[str, dict]:
        """Frames of the next sample by name (values SI), plus `_counter`."""
        frames: dict[str, dict] = {}
        while True:
            msg = self.bus.recv(timeout)
            assert msg is not None, "plant went quiet"
            fr = self.codec.decode(msg)
            if fr is None:
                continue
            if fr.name in ("DRV_STATUS", "SHAKER_STATUS"):
                self.status[fr.name] = fr.values
                self.status_log.append((self.n, fr.name, fr.values))
                continue
            frames[fr.name] = fr.values
            if fr.name == last_name:
                frames["_counter"] = fr.counter
                self.n += 1
                return frames

    def answer(self, echo: int, drive=(0.0,) * 4, currents=(0.0,) * 4, mode=RIG_RUN, damper=True,
               corrupt=False):
        self.heartbeat(mode)
        self.bus.send(self.codec.encode("RIG_DRIVE_CMD", {f"POST_SETPOINT_{c}": v for c, v in zip(CORNERS, drive)}))
        if damper:
            values = {f"COIL_CURRENT_{c}": v for c, v in zip(CORNERS, currents)}
            values["SAMPLE_ECHO"] = echo
            msg = self.codec.encode("RIG_DAMPER_CMD", values)
            if corrupt:
                msg.data = bytearray(msg.data)
                msg.data[-1] ^= 0x5A
            self.bus.send(msg)


def write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "plant.toml"
    p.write_text(text)
    return str(p)


def counts(stderr: str) -> str:
    return stderr.strip().splitlines()[-1]


@pytest.mark.parametrize("rate", [500, 250])
def test_realtime_sensor_frames_rate_counters_coherent(bus_spec, rate):
    """Real-time clock: one DAQ sample per period in the contract's order, one COUNTER per
    sample, consecutive; status frames every 10 / 20 ms (5 / 10 samples at 500 Hz)."""
    ctl = Controller(bus_spec)
    try:
        with PlantProc(bus_spec, "--model", "quarter", "--clock", "realtime", "--rate", str(rate)) as plant:
            seq, stamps = [], []
            order: list[str] = []
            while len(stamps) < 400:
                msg = ctl.bus.recv(5.0)
                assert msg is not None
                fr = ctl.codec.decode(msg)
                assert fr is not None, ctl.codec.drops
                order.append(fr.name)
                if fr.name.startswith("DAQ_") and fr.name != "DAQ_TIMING":  # the sample frames
                    seq.append((fr.name, fr.counter))
                if fr.name == "DAQ_ACCEL_BODY":
                    stamps.append(msg.timestamp)
            assert plant.stop() == 0
    finally:
        ctl.close()
    daq = ["DAQ_POST", "DAQ_DEFLECTION", "DAQ_ACCEL_WHEEL", "DAQ_TYRE_LOAD", "DAQ_ACCEL_BODY"]
    first = order.index("DAQ_POST")
    start = next(i for i, (name, _) in enumerate(seq) if name == "DAQ_POST")
    samples = [seq[i:i + 5] for i in range(start, len(seq) - 4, 5)]
    assert len(samples) > 300
    for k, smp in enumerate(samples):
        assert [n for n, _ in smp] == daq
        assert len({c for _, c in smp}) == 1  # one coherent sample counter
        if k:
            assert smp[0][1] == (samples[k - 1][0][1] + 1) % 16  # consecutive
    # rate: the median period of the sample-complete frames (robust to a loaded machine)
    period = float(np.median(np.diff(stamps)))
    assert period == pytest.approx(1.0 / rate, rel=0.25)
    per_drv, per_shk = round(0.010 * rate), round(0.020 * rate)
    body = [i for i, n in enumerate(order) if n == "DAQ_ACCEL_BODY" and i > first]
    between = [order[a + 1:b] for a, b in itertools.pairwise(body)]
    drv = sum("DRV_STATUS" in g for g in between)
    shk = sum("SHAKER_STATUS" in g for g in between)
    assert drv == pytest.approx(len(between) / per_drv, abs=2)
    assert shk == pytest.approx(len(between) / per_shk, abs=2)


def test_lockstep_sweep_shows_body_mode_and_wheel_hop(bus_spec, tmp_path):
    """A 0.5-20 Hz log sweep on the FL post, sent as RIG_DRIVE_CMD frames: the body
    acceleration / post displacement response peaks near the body mode (1.2 Hz, Table 4.5) and
    again at the wheel hop (11 Hz). A light, almost viscous damper keeps both peaks sharp; a
    quiet accelerometer keeps the small body response near the wheel hop out of the noise
    (0.02 m/s^2 of default noise there is as large as the 2 mm drive's response)."""
    cfg = write(tmp_path, "[damper]\ncs = 500.0\na1 = 0.0\na2 = 1.0\na3 = 0.0\n[sensors]\naccel_std_mps2 = 0.0\n")
    ctl = Controller(bus_spec)
    try:
        with PlantProc(bus_spec, "--model", "quarter", "--clock", "lockstep", config=cfg) as plant:
            T, f0, f1, amp = 24.0, 0.5, 20.0, 0.002
            k = math.log(f1 / f0) / T
            post, body = [], []
            ctl.heartbeat()
            for n in range(int(T / DT)):
                fr = ctl.sample()
                post.append(fr["DAQ_POST"]["POST_DISP_FL"])
                body.append(fr["DAQ_ACCEL_BODY"]["BODY_ACCEL_FL"])
                t = n * DT
                sp = amp * math.sin(2 * math.pi * f0 * (math.exp(k * t) - 1) / k)
                ctl.answer(fr["_counter"], drive=(sp, 0.0, 0.0, 0.0))
            assert plant.stop() == 0
    finally:
        ctl.close()
    post, body = np.array(post), np.array(body)
    f, pxy = sps.csd(post, body, fs=1 / DT, nperseg=4096)
    _, pxx = sps.welch(post, fs=1 / DT, nperseg=4096)
    h = np.abs(pxy) / pxx
    band = (f > 0.7) & (f < 2.5)
    f_body = f[band][np.argmax(h[band])]
    band2 = (f > 6) & (f < 16)
    f_hop = f[band2][np.argmax(h[band2])]
    trough = h[(f > 3) & (f < 6)].min()
    assert f_body == pytest.approx(1.2, abs=0.2)
    assert f_hop == pytest.approx(11.0, abs=1.0)
    assert trough < 0.5 * min(h[band].max(), h[band2].max())  # two distinct peaks (measured 0.29)


def test_bench_current_step_changes_force_after_configured_lag(bus_spec, tmp_path):
    """Bench, lockstep: the rod moves at 10 mm/s; the coil current steps 0 -> 1.5 A and back.
    The force does not move before the dead time; it reaches 63 % of its change when the coil
    current (dead time, then first order) gives 63 % of the F_MR change (eq. 4.32 is quadratic
    in I, so not at dead time + time constant exactly), within one 2 ms sample, rising and
    falling with their own configured values."""
    from controllers.params import AUTOMOTIVE_DAMPER as d
    td_r, tau_r, td_f, tau_f = 0.006, 0.010, 0.014, 0.020
    cfg = write(tmp_path, f"[lag]\ndead_time_rise = {td_r}\ntime_constant_rise = {tau_r}\n"
                          f"dead_time_fall = {td_f}\ntime_constant_fall = {tau_f}\n")
    ctl = Controller(bus_spec)
    try:
        with PlantProc(bus_spec, "--model", "bench", "--clock", "lockstep", config=cfg) as plant:
            ctl.heartbeat()
            force, current = [], []
            n_up, n_down, n_end = 300, 500, 700
            for n in range(n_end):
                fr = ctl.sample(last_name="BENCH_FORCE")
                force.append(fr["BENCH_FORCE"]["FORCE"])
                current.append(ctl.status.get("DRV_STATUS", {}).get("COIL_CURRENT_FL", 0.0))
                i = 1.5 if n_up <= n < n_down else 0.0
                ctl.answer(fr["_counter"], drive=(0.010 * n * DT, 0, 0, 0), currents=(i, 0, 0, 0))
            assert plant.stop() == 0
    finally:
        ctl.close()
    force = np.array(force)
    for n0, td, tau, i0, i1 in ((n_up, td_r, tau_r, 0.0, 1.5), (n_down, td_f, tau_f, 1.5, 0.0)):
        # expected: F_MR(i(t)) - F_MR(i0) = 0.632 (F_MR(i1) - F_MR(i0)), i(t) = i1 + (i0 - i1) e^{-(t - td)/tau}
        target = d.coulomb_force(i0) + (1 - math.exp(-1)) * (d.coulomb_force(i1) - d.coulomb_force(i0))
        ts = np.linspace(td, td + 5 * tau, 20001)
        fm = d.coulomb_force(i1 + (i0 - i1) * np.exp(-(ts - td) / tau))
        t_expected = ts[np.argmax((fm - target) * np.sign(i1 - i0) >= 0)]
        # sample n0's command acts from t_{n0}; force of sample m is at t_m
        before = force[n0 - 20:n0 + 1].mean()
        after = force[n0 + 150:n0 + 190].mean()
        change = after - before
        assert abs(change) > 500  # automotive damper: F_MR(1.5 A) - F_MR(0) = 1935 N
        dead = force[n0 + 1:n0 + int(td / DT)]  # strictly before the dead time ends
        assert np.max(np.abs(dead - before)) < 0.02 * abs(change)
        frac = (force[n0:] - before) / change
        k63 = int(np.argmax(frac >= 1 - math.exp(-1)))
        t63 = k63 * DT  # first sample at or past 63 %
        assert t_expected - 1e-9 <= t63 <= t_expected + DT + 1e-9
    assert max(current) == pytest.approx(1.5, abs=0.01)  # DRV_STATUS measured current


def run_fault(bus_spec, tmp_path, inject, n_ok=60, n_fault=60, extra_cfg=""):
    """Lockstep quarter, short lockstep timeout so a silent controller still advances time.
    `inject(ctl, n, counter)` answers sample n after the fault starts."""
    cfg = write(tmp_path, "[plant]\nlockstep_timeout_s = 0.01\n" + extra_cfg)
    ctl = Controller(bus_spec)
    try:
        with PlantProc(bus_spec, "--model", "quarter", "--clock", "lockstep", config=cfg) as plant:
            ctl.heartbeat()
            for _ in range(n_ok):
                fr = ctl.sample()
                ctl.answer(fr["_counter"], drive=(0.01, 0, 0, 0), currents=(1.0, 1.0, 1.0, 1.0))
            ok_status = dict(ctl.status)
            for n in range(n_fault):
                fr = ctl.sample()
                inject(ctl, n, fr["_counter"])
            ctl.sample()  # the plant has handled every frame of the last answer
            fault_status = dict(ctl.status)
            assert plant.stop() == 0
            return ok_status, fault_status, ctl, plant.stderr
    finally:
        ctl.close()


def test_watchdog_trips_when_commands_stop(bus_spec, tmp_path):
    ok, bad, ctl, _ = run_fault(bus_spec, tmp_path, lambda c, n, k: c.answer(k, drive=(0.01, 0, 0, 0), damper=False),
                                n_fault=110)
    assert ok["DRV_STATUS"]["WATCHDOG"] == 0 and ok["DRV_STATUS"]["COIL_CURRENT_FL"] == pytest.approx(1.0, abs=0.01)
    assert bad["DRV_STATUS"]["WATCHDOG"] == 1 and bad["DRV_STATUS"]["FAILSAFE"] == 1
    assert bad["DRV_STATUS"]["COIL_CURRENT_FL"] == pytest.approx(0.5, abs=0.01)  # fail-safe current, after the lag
    # it trips 50 ms (simulated) after the last command, at the next 10 ms status frame
    first = next(n for n, name, v in ctl.status_log if name == "DRV_STATUS" and v["WATCHDOG"] == 1)
    assert 60 + 25 <= first <= 60 + 25 + 6


def test_watchdog_trips_on_bad_crc_commands_which_are_counted(bus_spec, tmp_path):
    ok, bad, _, stderr = run_fault(
        bus_spec, tmp_path, lambda c, n, k: c.answer(k, drive=(0.01, 0, 0, 0), currents=(1.0,) * 4, corrupt=True))
    assert ok["DRV_STATUS"]["WATCHDOG"] == 0
    assert bad["DRV_STATUS"]["WATCHDOG"] == 1 and bad["DRV_STATUS"]["FAILSAFE"] == 1
    line = counts(stderr)
    assert "bad_crc 60" in line, line


def test_interlock_on_over_stroke_setpoint(bus_spec, tmp_path):
    ok, bad, _, _ = run_fault(
        bus_spec, tmp_path, lambda c, n, k: c.answer(k, drive=(0.15, 0, 0, 0), currents=(1.0,) * 4))
    assert ok["SHAKER_STATUS"]["STATE"] == 2  # RUNNING
    assert bad["SHAKER_STATUS"]["STATE"] == 3 and bad["SHAKER_STATUS"]["CAUSE"] == 1  # INTERLOCK SETPOINT_STROKE


def test_interlock_on_feedback_limit(bus_spec, tmp_path):
    ok, bad, _, _ = run_fault(
        bus_spec, tmp_path, lambda c, n, k: c.answer(k, drive=(0.05, 0, 0, 0), currents=(1.0,) * 4),
        extra_cfg="[shaker]\nfeedback_limit_m = 0.03\n")
    assert ok["SHAKER_STATUS"]["STATE"] == 2
    assert bad["SHAKER_STATUS"]["STATE"] == 3 and bad["SHAKER_STATUS"]["CAUSE"] == 2  # FEEDBACK_LIMIT


def test_estop_interlocks_shaker_and_failsafes_driver(bus_spec, tmp_path):
    ok, bad, _, _ = run_fault(
        bus_spec, tmp_path, lambda c, n, k: c.answer(k, drive=(0.01, 0, 0, 0), currents=(1.0,) * 4, mode=RIG_ESTOP))
    assert ok["DRV_STATUS"]["FAILSAFE"] == 0
    assert bad["SHAKER_STATUS"]["STATE"] == 3 and bad["SHAKER_STATUS"]["CAUSE"] == 3  # INTERLOCK ESTOP
    assert bad["DRV_STATUS"]["FAILSAFE"] == 1 and bad["DRV_STATUS"]["WATCHDOG"] == 0
    assert bad["DRV_STATUS"]["COIL_CURRENT_FL"] == pytest.approx(0.5, abs=0.01)


def test_drive_timeout_holds_shaker(bus_spec, tmp_path):
    def no_drive(c, n, k):
        values = {f"COIL_CURRENT_{cn}": 1.0 for cn in CORNERS}
        values["SAMPLE_ECHO"] = k
        c.heartbeat()
        c.bus.send(c.codec.encode("RIG_DAMPER_CMD", values))

    _, bad, _, _ = run_fault(bus_spec, tmp_path, no_drive)
    assert bad["SHAKER_STATUS"]["STATE"] == 4 and bad["SHAKER_STATUS"]["CAUSE"] == 4  # HOLD DRIVE_TIMEOUT
    assert bad["DRV_STATUS"]["WATCHDOG"] == 0


def test_bad_frames_are_counted_and_ignored(bus_spec, tmp_path):
    """Bad CRC, wrong length, unknown ID and a repeated counter: counted by reason, the plant
    goes on answering, exits 0. (The valid drive after a bad-CRC one is a counter skip: the
    sender's counter moved on; the codec drops it and resynchronises.)"""
    import can

    def junk(c, n, k):
        if n % 4 == 0:
            msg = c.codec.encode("RIG_DRIVE_CMD", {"POST_SETPOINT_FL": 0.01})
            msg.data = bytearray(msg.data)
            msg.data[0] ^= 0xFF
            c.bus.send(msg)
        elif n % 4 == 1:
            c.bus.send(can.Message(arbitration_id=c.codec.frame_id("RIG_HEARTBEAT"), data=b"\x02", is_extended_id=False))
        elif n % 4 == 2:
            c.bus.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))
        else:
            msg = c.codec.encode("RIG_HEARTBEAT", {"MODE": RIG_RUN})
            c.bus.send(msg)
            c.bus.send(msg)  # same counter again
        c.answer(k, drive=(0.01, 0, 0, 0), currents=(1.0,) * 4)

    _, bad, _, stderr = run_fault(bus_spec, tmp_path, junk, n_fault=40)
    assert bad["DRV_STATUS"]["WATCHDOG"] == 0 and bad["SHAKER_STATUS"]["STATE"] == 2
    line = counts(stderr)
    for reason in ("bad_crc 10", "wrong_length 10", "unknown_id 10", "counter_repeat 10", "counter_skip 10"):
        assert reason in line, line
    assert "lockstep timeouts 0" in line


def test_sigint_exits_zero_and_prints_counts(bus_spec):
    with PlantProc(bus_spec, "--model", "full", "--clock", "lockstep") as plant:
        plant.proc.send_signal(signal.SIGINT)
        assert plant.stop() == 0
    assert "rig plant: samples" in plant.stderr and "Traceback" not in plant.stderr
