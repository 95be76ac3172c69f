"""A lost damper driver, an interlocked shaker (SAFE) and feedback beyond its limit (ESTOP)
end a run with a one-line reason.

The plant here is a small scripted rig in a thread, on its own rigvbus channel (the real
plant cannot lose only its driver): it answers each RIG_DAMPER_CMD with the next DAQ sample
(lockstep), sends DRV_STATUS every 5 and SHAKER_STATUS every 10 samples, and injects its
fault after a number of samples.
"""
from __future__ import annotations

import threading

import pytest

from rig import CORNERS
from rig.bus import open_bus
from rig.loop.run import RunConfig, execute
from rig.loop.sample import DAQ_FRAMES
from rig.plant.process import fresh_channel, remove_channel
from rig.wire.codec import Codec

PREFIX = {"DAQ_POST": "POST_DISP", "DAQ_DEFLECTION": "DEFLECTION", "DAQ_ACCEL_WHEEL": "WHEEL_ACCEL",
          "DAQ_TYRE_LOAD": "TYRE_LOAD", "DAQ_ACCEL_BODY": "BODY_ACCEL"}


class ScriptedRig(threading.Thread):
    def __init__(self, spec: str, fault: str, after: int):
        super().__init__(daemon=True)
        self.bus = open_bus(spec)
        self.codec = Codec()
        self.fault, self.after = fault, after
        self.stop = threading.Event()
        self.n = 0

    def publish(self) -> None:
        n = self.n
        faulty = n >= self.after
        for name in DAQ_FRAMES:
            value = 60.0 if (faulty and self.fault == "accel" and name == "DAQ_ACCEL_BODY") else 0.0
            self.bus.send(self.codec.encode(name, {f"{PREFIX[name]}_{c}": value for c in CORNERS}, counter=n))
        if n % 5 == 0 and not (faulty and self.fault == "driver"):
            self.bus.send(self.codec.encode("DRV_STATUS", {}))
        if n % 10 == 0:
            state = 3 if faulty and self.fault == "interlock" else 2
            self.bus.send(self.codec.encode("SHAKER_STATUS", {"STATE": state, "CAUSE": 2 if state == 3 else 0}))
        self.n += 1

    def run(self) -> None:
        started = False
        while not self.stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            frame = self.codec.decode(msg)
            if frame is None:
                continue
            if frame.name == "RIG_HEARTBEAT" and not started:
                started = True
                self.publish()
            elif frame.name == "RIG_DAMPER_CMD" and frame.values["SAMPLE_ECHO"] == (self.n - 1) % 16:
                self.publish()

    def close(self) -> None:
        self.stop.set()
        self.join(5)
        self.bus.shutdown()


@pytest.mark.parametrize("fault,reason,mode,text", [
    ("driver", "lost_driver", "SAFE", "lost damper driver: no DRV_STATUS for"),
    ("interlock", "shaker_interlock", "SAFE", "shaker interlocked (cause: feedback beyond limit)"),
    ("accel", "feedback_limit", "ESTOP", "body acceleration 60.0 m/s^2 at FL beyond the limit 50.0"),
])
def test_node_fault_ends_the_run(fault, reason, mode, text):
    channel = fresh_channel("nodes")
    rig = ScriptedRig(f"rigvbus:{channel}", fault, after=200)
    rig.start()
    try:
        s = execute(RunConfig(controller="I", profile="random", duration=3.0, bus=f"rigvbus:{channel}", log=None))
    finally:
        rig.close()
        remove_channel(channel)
    assert s["exit_reason"] == reason and s["final_mode"] == mode
    assert s["message"].startswith(text) and "\n" not in s["message"]
    assert 200 <= s["samples"] < 1000
