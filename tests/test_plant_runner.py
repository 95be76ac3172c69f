"""PlantRunner frame handling without a process: garbage never raises, valid frames act."""
from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.codec import Codec
from rig.plant.runner import PlantRunner
from rig.plant.settings import build_settings
from rig.plant.sim import Plant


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
        assert r.handle(can.Message(arbitration_id=aid, data=data, is_extended_id=ext)) in (True, False)
    r.plant.step()
    r.encode_sample()
    assert r.decode_errors == 0
    assert len(r._frames) >= 5


def test_valid_damper_command_answers_the_sample_and_sets_currents():
    r = runner()
    ctl = Codec()
    hb = ctl.encode("RIG_HEARTBEAT", {"MODE": "RUN"})
    assert r.handle(hb) is False and r.seen_heartbeat
    wrong = ctl.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 1.2, "SAMPLE_ECHO": 5})
    assert r.handle(wrong) is False  # not the current sample (0)
    assert r.plant.driver.cmd[0] == 1.2  # but a valid command all the same
    right = ctl.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 1.5, "SAMPLE_ECHO": 0})
    assert r.handle(right) is True
    bad = ctl.encode("RIG_DAMPER_CMD", {"COIL_CURRENT_FL": 0.1, "SAMPLE_ECHO": 0})
    bad.data = bytearray(bad.data)
    bad.data[-1] ^= 1
    assert r.handle(bad) is False and r.codec.drops["bad_crc"] == 1
    assert r.plant.driver.cmd[0] == 1.5


def test_daq_frames_of_a_sample_share_the_sample_counter():
    r = runner()
    codec = Codec()
    for n in range(20):
        r.encode_sample()
        counters = {codec.decode(m).counter for m in r._frames if codec.name_of(m.arbitration_id).startswith("DAQ_")}
        assert counters == {n % 16}
        r.plant.step()
