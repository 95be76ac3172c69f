"""Bus parametrisation for integration tests: the virtual bus always, SocketCAN where vcan0 exists.

The ``bus_spec`` fixture (defined in conftest.py from BUS_SPECS and fresh_spec, so every test
module has it without an import)::

    def test_something(bus_spec):          # runs once per available bus
        bus = rig.bus.open_bus(bus_spec)   # "rigvbus:<fresh channel>" or "socketcan:vcan0"

``bus_spec`` gives every test its own rigvbus channel, so tests never see each other's frames.
``BUS_SPECS`` are the pytest params (bus kinds) for ``@pytest.mark.parametrize`` if you need
them directly; pass the kind to ``fresh_spec`` to get a spec.
"""
from __future__ import annotations

import uuid

import pytest

from rig.bus import socketcan_available

SOCKETCAN_CHANNEL = "vcan0"
SOCKETCAN_OK, SOCKETCAN_REASON = socketcan_available(SOCKETCAN_CHANNEL)

BUS_SPECS = [
    pytest.param("rigvbus", id="rigvbus"),
    pytest.param(
        "socketcan",
        id="socketcan",
        marks=[
            pytest.mark.socketcan,
            pytest.mark.skipif(not SOCKETCAN_OK, reason=f"SocketCAN: {SOCKETCAN_REASON}"),
        ],
    ),
]


def fresh_channel(prefix: str = "t") -> str:
    """A rigvbus channel name no other test uses."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


def fresh_spec(kind: str = "rigvbus") -> str:
    """A bus spec of this kind: a fresh rigvbus channel, or the SocketCAN vcan0."""
    if kind == "rigvbus":
        return f"rigvbus:{fresh_channel()}"
    if kind == "socketcan":
        return f"socketcan:{SOCKETCAN_CHANNEL}"
    raise ValueError(f"unknown bus kind {kind!r}")
