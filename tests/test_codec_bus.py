"""Codec frames survive a real python-can bus (the in-process `virtual` interface): what the
bus hands back (copied data, bus timestamps) decodes, in order, with no drops."""
from __future__ import annotations

import can

from rig.wire.codec import Codec, corner_dict, corner_values


def test_frames_through_a_python_can_bus_decode_in_order():
    tx, rx = Codec(), Codec()
    sender = can.Bus(interface="virtual", channel="codec-test", receive_own_messages=False)
    receiver = can.Bus(interface="virtual", channel="codec-test", receive_own_messages=False)
    try:
        for sample in range(20):
            for name in ("DAQ_POST", "DAQ_DEFLECTION", "DAQ_ACCEL_WHEEL", "DAQ_TYRE_LOAD", "DAQ_ACCEL_BODY"):
                sender.send(tx.encode(name, {}, counter=sample))
            sender.send(tx.encode("RIG_DAMPER_CMD", corner_dict("COIL_CURRENT", (0.1 * sample, 0, 1, 2))))
        frames = []
        while (msg := receiver.recv(timeout=0.5)) is not None:
            frame = rx.decode(msg, now=msg.timestamp)
            assert frame is not None, rx.drops
            frames.append(frame)
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert len(frames) == 20 * 6 and rx.total_drops == 0
    cmds = [f for f in frames if f.name == "RIG_DAMPER_CMD"]
    assert [f.counter for f in cmds] == [i % 16 for i in range(20)]
    assert corner_values(cmds[-1].values, "COIL_CURRENT")[0] == 1.9
    assert all(f.timestamp > 0 for f in frames)
