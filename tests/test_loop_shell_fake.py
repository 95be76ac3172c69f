"""The shell (rig.loop.shell.RigLoop) over a scripted in-memory bus and a fake clock: it sends
what the core's outputs say, when they say it, and waits for frames until each output's
deadline. No process, no real time: the clock moves only when the shell waits on recv."""
from __future__ import annotations

import itertools

import pytest

from rig import CORNERS
from rig.loop.run import RunConfig, build_core
from rig.loop.sample import DAQ_FRAMES
from rig.loop.shell import LoopOptions, RigLoop
from rig.wire.codec import Codec

RATE = 100.0
PERIOD = 1.0 / RATE


class ScriptedBus:
    """``frames``: (monotonic time, can.Message) in order. recv(timeout) returns the next one
    that is due by now + timeout (moving the clock to it), else moves the clock by timeout."""

    def __init__(self, frames):
        self.frames = list(frames)
        self.now = 0.0
        self.sent: list[tuple[float, object]] = []

    def clock(self) -> float:
        return self.now

    def recv(self, timeout=None):
        if self.frames and self.frames[0][0] <= self.now + (timeout or 0.0):
            at, msg = self.frames.pop(0)
            self.now = max(self.now, at)
            return msg
        self.now += timeout or 0.0
        return None

    def send(self, msg, timeout=None):
        self.sent.append((self.now, msg))

    def shutdown(self):
        pass


def plant_frames(codec: Codec, n: int, t0: float = 0.01):
    """Status frames, then n DAQ samples one period apart (all values 0)."""
    out = [(t0, codec.encode("DRV_STATUS", {"FAULT": 0})), (t0, codec.encode("SHAKER_STATUS", {"STATE": 1}))]
    for k in range(n):
        t = t0 + (k + 1) * PERIOD
        for name in DAQ_FRAMES:
            out.append((t, codec.encode(name, {}, counter=k)))
        if k % 5 == 4:  # status at 20 Hz
            out += [(t, codec.encode("DRV_STATUS", {"FAULT": 0})), (t, codec.encode("SHAKER_STATUS", {"STATE": 1}))]
    return out


@pytest.fixture
def loop_and_bus():
    def make(n_samples: int, duration: float = 1.0):
        codec = Codec()
        cfg = RunConfig(controller="passive", profile="random", duration=duration, rate=RATE, sensor_timeout=5)
        core, _profile, _controls = build_core(cfg, codec)
        bus = ScriptedBus(plant_frames(Codec(), n_samples))
        loop = RigLoop(bus, core, LoopOptions(), clock=bus.clock)  # type: ignore[arg-type]
        return loop, bus, Codec()
    return make


def test_the_shell_sends_each_output_when_the_core_says(loop_and_bus):
    loop, bus, rx = loop_and_bus(n_samples=40)
    result = loop.run()
    sent = [(t, rx.decode(m)) for t, m in bus.sent]
    names = [f.name for _, f in sent]
    # a heartbeat at once (idle tick), then one burst of the three command frames per sample
    assert names[0] == "RIG_HEARTBEAT" and sent[0][0] == 0.0
    bursts = [sent[i:i + 3] for i in range(len(sent)) if sent[i][1].name == "RIG_HEARTBEAT"
              and i + 2 < len(sent) and sent[i + 2][1].name == "RIG_DAMPER_CMD"]
    echoes = [b[2][1].values["SAMPLE_ECHO"] for b in bursts]
    assert echoes[:40] == [k % 16 for k in range(40)]  # every sample answered, in order
    # then the plant goes quiet: missed periods, lockstep timeout apart until the sensor timeout
    # trips SAFE, then at the loop period while the drive ramps down
    t_last = 0.01 + 40 * PERIOD  # the last sample's frames
    heartbeats = [(t, f.values["MODE"]) for t, f in sent if f.name == "RIG_HEARTBEAT" and t > t_last + 1e-9]
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(heartbeats)]  # loop times are epoch-based: ~0.2 us steps
    modes = [m for _, m in heartbeats]
    first_safe = modes.index(3)
    assert first_safe == 4 and set(modes[:first_safe]) == {2}  # the 5th missed period (sensor_timeout 5)
    assert heartbeats[0][0] - t_last == pytest.approx(0.25, abs=1e-6)
    assert gaps[:first_safe] == pytest.approx([0.25] * first_safe, abs=1e-6)  # lockstep: the plant may be slow
    rest = gaps[first_safe:]
    assert len(rest) >= 10 and rest == pytest.approx([PERIOD] * len(rest), abs=1e-6)  # tripped: the ramp at loop pace
    assert result.reason == "sensor_timeout" and result.stats.missed_periods == len(heartbeats)
    assert result.stats.samples == 40 and result.stats.sent_total == len(bus.sent)


def test_the_run_ends_when_the_profile_has_played(loop_and_bus):
    loop, bus, rx = loop_and_bus(n_samples=200, duration=0.5)
    result = loop.run()
    assert result.reason == "completed" and result.ok
    assert len(result.history["t"]) == 51  # steps 0..50 of a 0.5 s profile at 100 Hz
    last = rx.decode(bus.sent[-1][1])
    assert last.name == "RIG_DAMPER_CMD" and all(last.values[f"COIL_CURRENT_{c}"] == 0.5 for c in CORNERS)
    assert bus.frames  # the shell stopped at done, with the plant still sending
