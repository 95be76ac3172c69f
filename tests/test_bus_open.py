"""rig.bus.open_bus and friends: spec parsing, one-line BusError, SocketCAN detection."""
from __future__ import annotations

import can
import pytest
from bus_params import SOCKETCAN_OK, fresh_spec

from rig.bus import DEFAULT_BUS, open_bus, parse_spec, socketcan_available
from rig.bus.vbus import VirtualRigBus
from rig.errors import BusError, RigError


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("socketcan:can0", ("socketcan", "can0")),
        ("rigvbus:rig0", ("rigvbus", "rig0")),
        ("virtual:x", ("virtual", "x")),
        ("remote:ws://127.0.0.1:54701/", ("remote", "ws://127.0.0.1:54701/")),
        (None, ("rigvbus", "rig0")),
    ],
)
def test_parse_spec(spec, expected):
    assert parse_spec(spec) == expected


@pytest.mark.parametrize("spec", ["", "rigvbus", ":rig0", "rigvbus:", "  :  "])
def test_malformed_spec_is_a_one_line_bus_error(spec):
    with pytest.raises(BusError, match="expected INTERFACE:CHANNEL") as info:
        open_bus(spec)
    assert isinstance(info.value, RigError) and "\n" not in str(info.value)


def test_default_is_the_virtual_bus():
    assert DEFAULT_BUS == "rigvbus:rig0"
    bus = open_bus(None)
    try:
        assert isinstance(bus, VirtualRigBus) and bus.channel == "rig0"
    finally:
        bus.shutdown()


def test_python_can_cli_arguments_are_accepted():
    bus = open_bus(fresh_spec(), bitrate=1_000_000, single_handle=True, fd=True, data_bitrate=2_000_000)
    try:
        assert bus.protocol.name == "CAN_FD"
    finally:
        bus.shutdown()


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("nosuchinterface:x", "cannot open bus nosuchinterface:x:"),
        ("rigvbus:../escape", "cannot open bus rigvbus:../escape: rigvbus: bad channel name"),
    ],
)
def test_bus_that_cannot_open_is_a_one_line_bus_error(spec, words):
    with pytest.raises(BusError) as info:
        open_bus(spec)
    assert str(info.value).startswith(words) and "\n" not in str(info.value)


def test_socketcan_detection_matches_opening():
    ok, reason = socketcan_available("vcan0")
    assert ok == SOCKETCAN_OK
    if ok:
        assert reason == ""
        open_bus("socketcan:vcan0").shutdown()
    else:
        assert reason
        with pytest.raises(BusError, match=r"^cannot open bus socketcan:vcan0: "):
            open_bus("socketcan:vcan0")


def test_socketcan_detection_names_a_missing_interface():
    ok, reason = socketcan_available("nosuchcan7")
    assert not ok and reason


def test_send_burst_uses_send_many_where_the_bus_has_it():
    from rig.bus import send_burst

    class Plain:
        def __init__(self):
            self.calls = []

        def send(self, msg):
            self.calls.append(("send", msg))

    class Many(Plain):
        def send_many(self, msgs):
            self.calls.append(("send_many", list(msgs)))

    a, b, c = (can.Message(arbitration_id=k, is_extended_id=False) for k in (1, 2, 3))
    plain, many = Plain(), Many()
    send_burst(plain, [a, b, c])
    send_burst(many, [a, b, c])
    send_burst(many, [a])
    assert plain.calls == [("send", a), ("send", b), ("send", c)]
    assert many.calls == [("send_many", [a, b, c]), ("send", a)]
