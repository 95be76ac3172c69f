"""Bus access: open any python-can interface from an ``INTERFACE:CHANNEL`` spec.

The default is the virtual bus ``rigvbus`` (``rig.bus.vbus``) on channel ``rig0``.
"""
from __future__ import annotations

import os
import socket
from collections.abc import Sequence
from typing import Any

import can

from rig.errors import BusError

DEFAULT_BUS = "rigvbus:rig0"
LOCKSTEP_SPIN_S = 0.001  # rigvbus spin before sleep for lockstep peers [s]


def parse_spec(spec: str | None) -> tuple[str, str]:
    """Split ``INTERFACE:CHANNEL`` (only the first colon splits: ``remote:ws://h:1/``)."""
    spec = DEFAULT_BUS if spec is None else spec
    interface, sep, channel = spec.partition(":")
    interface, channel = interface.strip(), channel.strip()
    if not sep or not interface or not channel:
        raise BusError(f"bad bus spec {spec!r}: expected INTERFACE:CHANNEL, e.g. {DEFAULT_BUS}")
    return interface, channel


def open_bus(spec: str | None = None, **kwargs: Any) -> can.BusABC:
    """Open the bus named by ``spec`` (``None`` -> ``DEFAULT_BUS``); kwargs go to python-can.

    Raises ``BusError`` with a one-line message when the spec is malformed or the bus
    cannot be opened.
    """
    interface, channel = parse_spec(spec)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises many types (OSError, CanError, ImportError...)
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise BusError(f"cannot open bus {interface}:{channel}: {detail}") from exc


def tune_for_lockstep(bus: can.BusABC) -> None:
    """A lockstep peer answers within tens of microseconds: let a rigvbus bus poll for it
    (``LOCKSTEP_SPIN_S``) before sleeping, which on an idle VM makes lockstep runs 3-4x
    faster (README "Virtual bus"). An explicit ``RIGVBUS_SPIN_S`` wins; other buses are left
    as they are."""
    if "RIGVBUS_SPIN_S" not in os.environ and hasattr(bus, "spin_s"):
        bus.spin_s = LOCKSTEP_SPIN_S


def send_burst(bus: can.BusABC, msgs: Sequence[can.Message]) -> None:
    """Put `msgs` on the bus back to back: rigvbus's ``send_many`` (one lock, one wake-up of
    each reader, no other member's frame between them) where the bus has it, else frame by
    frame. Errors are python-can's, as from ``send``."""
    send_many = getattr(bus, "send_many", None)
    if send_many is not None and len(msgs) > 1:
        send_many(msgs)
    else:
        for msg in msgs:
            bus.send(msg)


def socketcan_available(channel: str = "vcan0") -> tuple[bool, str]:
    """Whether SocketCAN ``channel`` can be used here, and why not if it cannot."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False, "this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return False, f"kernel has no SocketCAN (AF_CAN): {exc.strerror or exc}"
    try:
        if not os.path.exists(f"/sys/class/net/{channel}"):
            return False, f"no network interface {channel} (ip link add dev {channel} type vcan)"
        try:
            sock.bind((channel,))
        except OSError as exc:
            return False, f"cannot bind to {channel}: {exc.strerror or exc}"
    finally:
        sock.close()
    return True, ""


__all__ = ["DEFAULT_BUS", "LOCKSTEP_SPIN_S", "open_bus", "parse_spec", "socketcan_available",
           "tune_for_lockstep"]
