"""An e-stop that only a person clears (issue 13, point 3; docs/safety.md), by injection: a
rogue bus member (a bus handle of this test process, with its own codec, so its frames carry
valid CRCs and consecutive counters) next to a real `rig plant` process and a real loop.

- a forged IDLE/ARMED pair after an ESTOP does not clear the latch, forged drives do not
  move the posts while latched;
- `rig reset` with the published challenge clears; a wrong or stale challenge does not;
- a run that finds a latch ends (`latched`) and leaves it latched;
- a second sender of a rig frame, or interleaved counters, is a bus-integrity fault (counted,
  logged, SAFE); a run after a gap is not;
- every trip, also one from a status frame, is a /rig/event record.
"""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest

from rig.bus import open_bus
from rig.logs.mcaplog import read_log
from rig.loop.run import RunConfig, execute
from rig.plant.process import PlantProcess
from rig.wire.codec import INTEGRITY_RESYNCS, Codec, corner_dict

INTERLOCK, READY = 3, 1


class Rogue:
    """A bus member that forges frames: valid CRC, its own consecutive counters."""

    def __init__(self, spec: str):
        self.bus = open_bus(spec)
        self.tx = Codec()
        self.rx = Codec()

    def close(self) -> None:
        self.bus.shutdown()

    def send(self, name: str, values: dict, times: int = 1) -> None:
        for _ in range(times):
            self.bus.send(self.tx.encode(name, values))

    def drive(self, mm: float, mode: str = "RUN") -> None:
        self.send("RIG_HEARTBEAT", {"MODE": mode})
        self.send("RIG_DRIVE_CMD", corner_dict("POST_SETPOINT", (mm * 1e-3,) * 4))
        self.send("RIG_DAMPER_CMD", {**corner_dict("COIL_CURRENT", (1.0,) * 4), "SAMPLE_ECHO": 0})

    def frames(self, seconds: float, names=("SHAKER_STATUS", "DRV_LATCH", "DAQ_POST")):
        """Every frame of `names` for `seconds` (counters not checked: a listener that joins)."""
        ids = {self.rx.frame_id(n) for n in names}
        while self.bus.recv(0.0) is not None:  # skip the backlog: only what comes from now on
            pass
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.bus.recv(0.01)
            if msg is None or msg.arbitration_id not in ids:
                continue
            self.rx.reset_rx()
            frame = self.rx.decode(msg)
            if frame is not None:
                out.append(frame)
        return out

    def status(self, seconds: float = 0.3) -> dict:
        """The last SHAKER_STATUS and DRV_LATCH values seen within `seconds`."""
        last = {}
        for frame in self.frames(seconds, ("SHAKER_STATUS", "DRV_LATCH")):
            last[frame.name] = frame.values
        return last

    def wait_status(self, cond, timeout: float = 5.0) -> dict:
        end = time.monotonic() + timeout
        st = {}
        while time.monotonic() < end:
            st = {**st, **self.status(0.1)}
            if len(st) == 2 and cond(st):
                return st
        raise AssertionError(f"status never met the condition: {st}")


def latched(st: dict) -> bool:
    return st["SHAKER_STATUS"]["STATE"] == INTERLOCK and st["DRV_LATCH"]["LATCHED"] == 1


def rig_reset(spec: str) -> tuple[int, dict]:
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "reset", "--bus", spec, "--json"],
                          capture_output=True, text=True, timeout=60)
    return proc.returncode, json.loads(proc.stdout)


@pytest.fixture
def realtime_plant():
    with PlantProcess("quarter", "realtime") as plant:
        yield plant


def test_forged_frames_do_not_clear_a_latch_and_only_the_published_challenge_does(realtime_plant):
    spec = realtime_plant.bus_spec
    rogue = Rogue(spec)
    try:
        for _ in range(100):  # a run: the FL post goes to 5 mm
            rogue.drive(5.0)
            time.sleep(0.002)
        posts = [f.values["POST_DISP_FL"] for f in rogue.frames(0.05, ("DAQ_POST",))]
        assert posts and abs(posts[-1] - 0.005) < 0.5e-3
        rogue.send("RIG_HEARTBEAT", {"MODE": "ESTOP"}, times=2)  # an ESTOP from any sender latches
        st = rogue.wait_status(latched)
        assert st["SHAKER_STATUS"]["CAUSE"] == 3 and st["DRV_LATCH"]["CAUSE"] == 1
        challenges = (st["SHAKER_STATUS"]["CHALLENGE"], st["DRV_LATCH"]["CHALLENGE"])
        assert all(1 <= c <= 0xFFFF for c in challenges)

        # forged re-arm: IDLE and ARMED pairs (consecutive counters), then drives to 50 mm
        for mode in ("IDLE", "ARMED", "IDLE", "ARMED"):
            rogue.send("RIG_HEARTBEAT", {"MODE": mode}, times=2)
        moved = []
        for k in range(150):
            rogue.drive(50.0, mode="ARMED" if k % 2 else "RUN")
            if k % 10 == 0:
                moved += [f.values["POST_DISP_FL"] for f in rogue.frames(0.004, ("DAQ_POST",))]
            time.sleep(0.002)
        moved += [f.values["POST_DISP_FL"] for f in rogue.frames(0.1, ("DAQ_POST",))]
        assert moved and max(moved) < 0.0055, max(moved)  # never toward 50 mm: ramping to neutral
        st = rogue.status()
        assert latched(st) and (st["SHAKER_STATUS"]["CHALLENGE"], st["DRV_LATCH"]["CHALLENGE"]) == challenges

        # a wrong answer changes nothing
        wrong = {"SHAKER_CHALLENGE": challenges[0] ^ 0x5A5A, "DRV_CHALLENGE": challenges[1] ^ 0x0F0F}
        rogue.send("RIG_RESET", wrong, times=2)
        assert latched(rogue.status())

        # the person's reset: the published challenge clears both
        code, out = rig_reset(spec)
        assert code == 0 and out["was_latched"] and out["cleared"], out
        assert out["after"]["shaker"]["state"] == "READY" and not out["after"]["driver"]["latched"]
        st = rogue.wait_status(lambda s: not latched(s))
        assert st["SHAKER_STATUS"]["STATE"] == READY and st["SHAKER_STATUS"]["CHALLENGE"] == 0
        assert st["DRV_LATCH"] == {**st["DRV_LATCH"], "LATCHED": 0, "CHALLENGE": 0}

        # a new latch draws new challenges: the old (stale) answer does not clear it
        rogue.send("RIG_HEARTBEAT", {"MODE": "ESTOP"}, times=2)
        st = rogue.wait_status(latched)
        fresh = (st["SHAKER_STATUS"]["CHALLENGE"], st["DRV_LATCH"]["CHALLENGE"])
        assert fresh != challenges
        rogue.send("RIG_RESET", {"SHAKER_CHALLENGE": challenges[0], "DRV_CHALLENGE": challenges[1]}, times=2)
        assert latched(rogue.status())
        code, out = rig_reset(spec)
        assert code == 0 and out["cleared"]
        code, out = rig_reset(spec)  # nothing latched: nothing to do, still exit 0
        assert code == 0 and not out["was_latched"] and not out["cleared"]
    finally:
        rogue.close()


def test_a_new_run_does_not_clear_a_latch_it_finds(realtime_plant, tmp_path):
    spec = realtime_plant.bus_spec
    rogue = Rogue(spec)
    try:
        rogue.send("RIG_HEARTBEAT", {"MODE": "ESTOP"}, times=2)
        rogue.wait_status(latched)
        log = tmp_path / "run.mcap"
        run = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--bus", spec, "--clock", "realtime",
                              "--duration", "1", "--controller", "passive", "--log", str(log), "--json"],
                             capture_output=True, text=True, timeout=120)
        summary = json.loads(run.stdout)
        assert run.returncode == 3 and summary["exit_reason"] == "latched", run.stderr
        assert "rig reset" in summary["message"]
        assert summary["run_samples"] == 0  # it never armed
        assert latched(rogue.status())  # the run's IDLE heartbeats did not clear it
        events = [r for _, r in read_log(str(log)).topic("event") if r["kind"] == "trip"]
        assert [e["reason"] for e in events] == ["latched"]
        assert events[0]["source"] in ("SHAKER_STATUS", "DRV_LATCH")
        assert rig_reset(spec)[0] == 0
    finally:
        rogue.close()


def test_rig_reset_without_a_plant_is_a_one_line_error():
    from bus_params import fresh_spec

    proc = subprocess.run([sys.executable, "-m", "rig.cli", "reset", "--bus", fresh_spec(), "--timeout", "0.3"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        "rig reset: error: no SHAKER_STATUS or DRV_LATCH within 0.3 s: is a plant on the bus?"]


def _run_with_rogue(tmp_path, rogue_action, duration: float = 3.0):
    """A lockstep run joined to a plant the test started, with `rogue_action(rogue)` run in
    a thread once the run's samples flow. Returns (summary, log data)."""
    with PlantProcess("quarter", "lockstep") as plant:
        rogue = Rogue(plant.bus_spec)
        done = threading.Event()

        def act():
            try:
                end = time.monotonic() + 30
                while time.monotonic() < end and not done.is_set():
                    if rogue.frames(0.05, ("DAQ_ACCEL_BODY",)):
                        break
                time.sleep(0.3)
                if not done.is_set():
                    rogue_action(rogue)
            finally:
                rogue.close()

        th = threading.Thread(target=act)
        th.start()
        try:
            log = tmp_path / "run.mcap"
            summary = execute(RunConfig(controller="passive", duration=duration, bus=plant.bus_spec,
                                        clock="lockstep", log=str(log)))
        finally:
            done.set()
            th.join(30)
        return summary, read_log(str(log))


def test_a_second_rig_controller_on_the_bus_is_a_bus_integrity_fault(tmp_path):
    def second_controller(rogue):
        for _ in range(5):
            rogue.send("RIG_HEARTBEAT", {"MODE": "RUN"})
            time.sleep(0.005)

    summary, log = _run_with_rogue(tmp_path, second_controller)
    assert summary["exit_reason"] == "bus_integrity", summary["message"]
    assert summary["final_mode"] == "SAFE"
    assert summary["frames"]["integrity_faults"].get("RIG_HEARTBEAT", 0) >= 1
    events = [r for _, r in log.topic("event")]
    assert [e["message"] for e in events if e["kind"] == "bus_integrity"] == ["RIG_HEARTBEAT"]
    trips = [e for e in events if e["kind"] == "trip"]
    assert trips and trips[0]["reason"] == "bus_integrity" and trips[0]["source"] == "bus_integrity"


def test_interleaved_daq_counters_are_a_bus_integrity_fault(tmp_path):
    def forger(rogue):
        for _ in range(20):  # a second DAQ_TYRE_LOAD sender, with its own counter
            rogue.send("DAQ_TYRE_LOAD", corner_dict("TYRE_LOAD", (0.0,) * 4))
            time.sleep(0.01)

    summary, log = _run_with_rogue(tmp_path, forger)
    assert summary["exit_reason"] == "bus_integrity", summary["message"]
    assert summary["frames"]["integrity_faults"].get("DAQ_TYRE_LOAD", 0) >= 1
    assert any(e["kind"] == "bus_integrity" and e["message"] == "DAQ_TYRE_LOAD" for _, e in log.topic("event"))


def test_runs_after_a_gap_on_one_plant_are_not_second_senders(tmp_path):
    with PlantProcess("quarter", "lockstep") as plant:
        for k in range(2):
            s = execute(RunConfig(controller="passive", duration=1.0, bus=plant.bus_spec, clock="lockstep",
                                  log=str(tmp_path / f"run{k}.mcap")))
            assert s["exit_reason"] == "completed", s["message"]
            assert s["frames"]["integrity_faults"] == {}


def test_a_trip_from_a_status_frame_is_a_rig_event(tmp_path):
    """The shaker interlocks on its own feedback limit (4 mm, below the 10 mm drive): the
    loop trips on SHAKER_STATUS, and the log says so in a trip record."""
    cfg = tmp_path / "tight.toml"
    cfg.write_text("[shaker]\nfeedback_limit_m = 0.004\n")
    log = tmp_path / "run.mcap"
    s = execute(RunConfig(controller="passive", duration=2.0, plant_config=str(cfg), log=str(log)))
    assert s["exit_reason"] == "shaker_interlock"
    trips = [r for _, r in read_log(str(log)).topic("event") if r["kind"] == "trip"]
    assert [(t["reason"], t["source"], t["mode"]) for t in trips] == [("shaker_interlock", "SHAKER_STATUS", "SAFE")]
    assert "feedback beyond limit" in trips[0]["message"]


# -- the codec's second-sender rule, frame by frame ------------------------------------------

def _daq(codec, counter, t):
    msg = codec.encode("DAQ_POST", corner_dict("POST_DISP", (0.0,) * 4), counter)
    msg.timestamp = t
    return msg


def test_interleaved_counters_are_flagged_a_lost_frame_and_a_restart_are_not():
    a, rx = Codec(), Codec()
    seen = []
    rx.on_integrity = lambda name, detail: seen.append(name)
    t = 100.0
    for k in range(40):  # one sender, every 7th frame corrupted: explained skips only
        msg = _daq(a, k, t + 0.002 * k)
        if k % 7 == 3:
            msg.data = bytearray(msg.data)
            msg.data[0] ^= 1
        rx.decode(msg)
    # frames 40-43 lost in transport (never seen): frame 44 is one unexplained skip
    for k in range(44, 60):
        rx.decode(_daq(a, k, t + 0.002 * k))
    assert rx.drops["bad_crc"] == 6 and rx.drops["counter_skip"] == 7 and seen == []
    # the sender stops; another starts after a gap with its own counter: one resync
    b = Codec()
    for k in range(30):
        rx.decode(_daq(b, k + 9, t + 1.0 + 0.002 * k))
    assert seen == [] and rx.integrity_faults == {}
    # two senders interleaving
    c = Codec()
    for k in range(12):
        rx.decode(_daq(b, 39 + k, t + 2.0 + 0.004 * k))
        rx.decode(_daq(c, 5 + k, t + 2.001 + 0.004 * k))
    assert seen and set(seen) == {"DAQ_POST"} and rx.integrity_faults["DAQ_POST"] == len(seen)
    assert INTEGRITY_RESYNCS >= 2


def test_slow_resyncs_spread_over_time_are_not_flagged():
    a, rx = Codec(), Codec()
    t = 0.0
    for k in range(300):
        # a repeated frame every 0.6 s: fewer than INTEGRITY_RESYNCS within the 1 s window
        rx.decode(_daq(a, k, t))
        if k % 60 == 0:
            rx.decode(_daq(Codec(), k, t))  # same counter again: a repeat
        t += 0.01
    assert rx.drops["counter_repeat"] == 5 and rx.integrity_faults == {}


def test_reset_frame_fields_are_the_two_challenges():
    """RIG_RESET carries exactly the two 16-bit challenges (the DBC is the contract)."""
    codec = Codec()
    msg = codec.encode("RIG_RESET", {"SHAKER_CHALLENGE": 0xFFFF, "DRV_CHALLENGE": 1})
    back = Codec().decode(msg)
    assert back.values["SHAKER_CHALLENGE"] == 0xFFFF and back.values["DRV_CHALLENGE"] == 1


def test_an_estop_on_a_joined_plant_says_how_to_clear_the_latch():
    from types import SimpleNamespace

    from rig.loop.run import _latch_hint
    from rig.loop.safety import Mode

    result = SimpleNamespace(mode=Mode.ESTOP, message="body acceleration 60.0 m/s^2 at FL beyond the limit")
    joined = _latch_hint(RunConfig(bus="rigvbus:bench"), result)
    assert joined.endswith("; the shaker and the driver stay latched: rig reset --bus rigvbus:bench")
    assert _latch_hint(RunConfig(), result) == result.message  # its own plant ends with the run
    assert _latch_hint(RunConfig(bus="rigvbus:bench"), SimpleNamespace(mode=Mode.SAFE, message="x")) == "x"
