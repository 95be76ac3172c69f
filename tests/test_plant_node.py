"""PlantRunner frame handling without a process: garbage never raises, valid frames act."""
from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.plant.devices import seeded_challenges
from rig.plant.node import ANSWER, PlantRunner
from rig.plant.settings import build_settings
from rig.plant.sim import Plant
from rig.wire.codec import Codec

CHALLENGE_SEED = 5
# the plant's first two latch challenges: the driver's (it sees the ESTOP first), the shaker's
DRV_CHALLENGE, SHAKER_CHALLENGE = (lambda draw: (draw(), draw()))(seeded_challenges(CHALLENGE_SEED))


def _reset_frame(codec):
    """The person's reset (rig reset) answering the plant's first latch."""
    return codec.encode("RIG_RESET", {"SHAKER_CHALLENGE": SHAKER_CHALLENGE, "DRV_CHALLENGE": DRV_CHALLENGE})


class StubBus:
    """Just enough of a bus for PlantRunner.handle / encode_sample."""

    def __init__(self):
        self.sent: list[can.Message] = []

    def send(self, msg):
        self.sent.append(msg)

    def recv(self, timeout=None):
        return None


def runner(clock="lockstep"):
    return PlantRunner(Plant(build_settings({})), StubBus(), Codec(), clock)


IDS = st.sampled_from([0x080, 0x100, 0x110, 0x200, 0x300, 0x7FF, 0x123])


_SHARED = runner()  # one plant for every example: its state only accumulates more garbage


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(st.tuples(IDS, st.binary(max_size=8), st.booleans()), max_size=30))
def test_garbage_frames_never_raise_and_the_plant_still_steps(frames):
    r = _SHARED
    for aid, data, ext in frames:
        assert r.handle(can.Message(arbitration_id=aid, data=data, is_extended_id=ext)) in (0, 1, 2)
    r.plant.step()
    r.encode_sample()
    assert r.decode_errors == 0
    assert len(r._frames) >= 5


def test_valid_damper_command_answers_the_sample_and_sets_currents():
    r = runner()
    ctl = Codec()
    hb = ctl.encode("RIG_HEARTBEAT", {"MODE": "RUN"})
    assert r.handle(hb) == 0 and r.seen_heartbeat
    wrong = ctl.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 1.2, "SAMPLE_ECHO": 5})
    assert r.handle(wrong) == 0  # not the current sample (0)
    assert r.plant.driver.cmd[0] == 1.2  # but a valid command all the same
    right = ctl.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 1.5, "SAMPLE_ECHO": 0})
    assert r.handle(right) == ANSWER
    bad = ctl.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 0.1, "SAMPLE_ECHO": 0})
    bad.data = bytearray(bad.data)
    bad.data[-1] ^= 1
    assert r.handle(bad) == 0 and r.codec.drops["bad_crc"] == 1
    assert r.plant.driver.cmd[0] == 1.5


def test_daq_frames_of_a_sample_share_the_sample_counter():
    r = runner()
    codec = Codec()
    sample_names = {name for name, _ in r.plant.model.sample_frames}
    for n in range(20):
        r.encode_sample()
        counters = {codec.decode(m).counter for m in r._frames if codec.name_of(m.arbitration_id) in sample_names}
        assert counters == {n % 16}
        r.plant.step()


class ScriptedBus:
    """A controller in a bus: after each complete sample the plant sends, it queues that tick's
    heartbeat, drive and damper command from `script(n, echo)` (a list of frames)."""

    def __init__(self, script, last_name):
        self.codec = Codec()
        self.script = script
        self.last_id = self.codec.frame_id(last_name)
        self.queue: list[can.Message] = []
        self.sent: list[bytes] = []
        self.n = 0

    def send(self, msg):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        if msg.arbitration_id == self.last_id:
            echo = self.codec.decode(msg).counter
            self.queue.extend(self.script(self.codec, self.n, echo))
            self.n += 1

    def send_many(self, msgs):
        for m in msgs:
            self.send(m)

    def recv(self, timeout=None):
        return self.queue.pop(0) if self.queue else None


def _script(codec, n, echo):
    import math

    mode = "ESTOP" if 300 <= n < 305 else ("IDLE" if 305 <= n < 310 else "RUN")
    frames = [_reset_frame(codec)] if n == 306 else []
    frames += [codec.encode("RIG_HEARTBEAT", {"MODE": mode}),
              codec.encode("RIG_DRIVE_CMD", {f"POST_SETPOINT_{c}": 0.01 * math.sin(0.03 * n + k)
                                             for k, c in enumerate(("FL", "FR", "RL", "RR"))})]
    if not 150 <= n < 190:  # the controller goes quiet for 80 ms: the driver watchdog trips
        currents = {f"COIL_CURRENT_{c}": 1.0 + math.sin(0.05 * n + k) for k, c in enumerate(("FL", "FR", "RL", "RR"))}
        currents["SAMPLE_ECHO"] = echo
        frames.append(codec.encode("RIG_DAMPER_CMD", currents))
    return frames


def test_early_step_gives_exactly_the_normal_lockstep_frames():
    """Stepping on the tick's drive command (before its damper command, which cannot act
    within the step) sends bit for bit the frames of the normal order, through changing
    currents, a watchdog trip and recovery, and an e-stop, its reset and re-arm."""
    out = {}
    for model, last in (("full", "DAQ_ACCEL_BODY"), ("bench", "BENCH_FORCE")):
        for early in (False, True):
            bus = ScriptedBus(_script, last)
            r = PlantRunner(Plant(build_settings({"plant": {"model": model}}), challenge_seed=CHALLENGE_SEED), bus, Codec(),
                            "lockstep",
                            lockstep_timeout_s=1e-4, max_samples=400, early_steps=early)
            r.seen_heartbeat = True
            r.run_lockstep()
            out[model, early] = (bus.sent, r.lockstep_timeouts, r.plant.driver.trips,
                                 (r.plant.driver.resets, r.plant.shaker.resets))
            if early:
                assert r.early_count > 300  # the early path did run
        assert out[model, True] == out[model, False]
        assert out[model, True][1] == 40 and out[model, True][2] == 1  # the quiet spell was there
        assert out[model, True][3] == (1, 1)  # the reset cleared both latches


def test_encoded_sample_is_the_codec_encode_of_the_sample_dicts():
    """The runner's positional encoders give byte for byte what Codec.encode gives for the
    plant's sample as {signal: value} dicts (DAQ frames with the sample counter); also with a
    sensor whose noise is off (its signals stay exact, the others keep their noise stream)."""
    import math

    for model, sensors in (("quarter", {}), ("full", {}), ("bench", {}), ("quarter", {"accel_std_mps2": 0.0}),
                           ("full", {"disp_std_m": 0.0}), ("bench", {"force_std_n": 0.0})):
        settings = build_settings({"plant": {"model": model}, "sensors": sensors})
        a, b = Plant(settings), Plant(settings)
        r = PlantRunner(a, StubBus(), Codec(), "lockstep")
        ref = Codec()
        for p in (a, b):
            p.on_heartbeat(2)
        for n in range(60):
            for p in (a, b):
                p.on_drive_cmd({f"POST_SETPOINT_{c}": 0.01 * math.sin(0.3 * n) for c in ("FL", "FR", "RL", "RR")})
                p.on_damper_cmd({f"COIL_CURRENT_{c}": 1.0 + math.sin(0.2 * n) for c in ("FL", "FR", "RL", "RR")})
            r.encode_sample()
            want = [ref.encode(name, values, b.n % 16 if name.startswith(("DAQ_", "BENCH_")) else None)
                    for name, values in b.sample()]
            timing = ref.frame_id("DAQ_TIMING")  # the runner's own report, every 100 ms (50 samples)
            assert [(m.arbitration_id, bytes(m.data)) for m in r._frames if m.arbitration_id != timing] == \
                   [(m.arbitration_id, bytes(m.data)) for m in want], (model, sensors, n)
            assert sum(m.arbitration_id == timing for m in r._frames) == (n % 50 == 0)
            a.step()
            b.step()


def test_rig_plant_keeps_openblas_to_one_thread():
    """`rig plant` sets every loaded OpenBLAS to one thread (its idle workers spin beside the
    plant), also when numpy and scipy were loaded before (the CLI loads them for other
    commands). Checked in a fresh interpreter through OpenBLAS's own get_num_threads."""
    import json
    import os
    import subprocess
    import sys

    code = """
import ctypes, json, os
import numpy, scipy.linalg
from rig.commands.plant import one_blas_thread
def counts():
    paths = {l.split()[-1] for l in open('/proc/self/maps') if 'openblas' in l and '/' in l}
    out = []
    for path in sorted(paths):
        lib = ctypes.CDLL(path)
        for sym in ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',
                    'openblas_get_num_threads64_', 'openblas_get_num_threads'):
            if hasattr(lib, sym):
                out.append(getattr(lib, sym)())
                break
    return out
one_blas_thread()
print(json.dumps([counts(), os.environ['OPENBLAS_NUM_THREADS']]))
"""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    counts, var = json.loads(out.stdout)
    assert counts and all(c == 1 for c in counts), counts  # numpy's and scipy's OpenBLAS
    assert var == "1"


def _tick_frames(codec, n):
    """Heartbeat and drive of tick n (an e-stop at 300-304, a reset at 306 and re-arm)."""
    import math

    mode = "ESTOP" if 300 <= n < 305 else ("IDLE" if 305 <= n < 310 else "RUN")
    return [_reset_frame(codec)] * (n == 306) + [codec.encode("RIG_HEARTBEAT", {"MODE": mode}),
            codec.encode("RIG_DRIVE_CMD", {f"POST_SETPOINT_{c}": 0.01 * math.sin(0.03 * n + k)
                                           for k, c in enumerate(("FL", "FR", "RL", "RR"))})]


def _damper_frame(codec, n, echo):
    import math

    currents = {f"COIL_CURRENT_{c}": 1.0 + math.sin(0.05 * n + k) for k, c in enumerate(("FL", "FR", "RL", "RR"))}
    currents["SAMPLE_ECHO"] = echo
    return codec.encode("RIG_DAMPER_CMD", currents)


class AheadBus(ScriptedBus):
    """The controller of scripts/bench_plant.py: tick 0's heartbeat and drive before the
    first sample, then after each sample its damper command followed by the next tick's
    heartbeat and drive (the drive is a profile, known ahead)."""

    def __init__(self, last_name):
        super().__init__(None, last_name)
        self.queue = _tick_frames(self.codec, 0)

    def send(self, msg):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        if msg.arbitration_id == self.last_id:
            echo = self.codec.decode(msg).counter
            self.queue += [_damper_frame(self.codec, self.n, echo), *_tick_frames(self.codec, self.n + 1)]
            self.n += 1


def test_drive_sent_ahead_gives_exactly_the_normal_lockstep_frames():
    """bench_plant's controller sends each tick's heartbeat and drive with the previous
    tick's damper command. The plant stops reading at that damper command (its go signal),
    so the next tick's frames wait in the queue until it has sent the next sample: the
    frames it sends are bit for bit those of the normal order (heartbeat, drive, damper
    command after each sample), through changing currents and an e-stop and re-arm."""
    def normal(codec, n, echo):
        return [*_tick_frames(codec, n), _damper_frame(codec, n, echo)]

    for model in ("quarter", "full"):
        out = []
        normal_bus = ScriptedBus(normal, "DAQ_ACCEL_BODY")
        normal_bus.queue = _tick_frames(normal_bus.codec, 0)[:1]  # the heartbeat that starts the plant
        for bus in (normal_bus, AheadBus("DAQ_ACCEL_BODY")):
            r = PlantRunner(Plant(build_settings({"plant": {"model": model}}), challenge_seed=CHALLENGE_SEED), bus, Codec(),
                            "lockstep",
                            lockstep_timeout_s=1e-4, max_samples=400)
            r.run()
            out.append((bus.sent, r.lockstep_timeouts, r.early_count, r.plant.shaker.trips,
                        (r.plant.driver.resets, r.plant.shaker.resets)))
        assert out[0] == out[1], model
        assert out[0][1] == 0 and out[0][2] >= 390 and out[0][3].get("ESTOP") == 1, (model, out[0][1:])
        assert out[0][4] == (1, 1)  # the reset cleared both latches
