"""A Foxglove WebSocket client for the live-view tests (the `websockets` package speaking the
Foxglove protocol): connect when the server is up, subscribe to every advertised channel, keep
what arrives until the server closes."""
from __future__ import annotations

import json
import re
import socket
import struct
import subprocess
import time
from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
UNKNOWN_CHANNEL = re.compile(r"Unknown channel ID: (\d+)")
"""The SDK's answer to a subscription of a channel it has just advertised but not yet entered
in the client's channel map: foxglove-sdk (0.30) ConnectedClient::advertise_channels sends the
advertisement before it records the channel, so a client that subscribes at once can beat it
(seen in CI for /rig/sample). The client subscribes again, once, as an app reconnecting would."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listeners(port: int) -> list[str]:
    """Local addresses listening on TCP ``port`` (IPv4 and IPv6), from /proc/net/tcp*."""
    out = []
    for name in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, _remote, state = line.split()[1:4]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":
                if name == "tcp":
                    out.append(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
                else:
                    out.append("ipv6:" + addr)
    return out


def connect_when_up(port: int, proc: subprocess.Popen | None = None, timeout: float = 120.0,
                    alive=None):
    """A connected client once the server on ``port`` accepts; AssertionError when ``proc``
    ended (or ``alive()`` is false) first, or after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else proc.returncode
        if alive is not None and not alive():
            raise AssertionError("the command ended before its live server came up")
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5,
                           max_size=None)
        except OSError:
            time.sleep(0.02)
    raise AssertionError("live server did not come up")


def collect(ws, timeout: float = 60.0) -> dict:
    """Subscribe to every channel the server advertises; messages by topic as (log time [ns],
    payload) until the server closes. Returns channels (id -> advertisement), got, statuses."""
    channels: dict[int, dict] = {}
    got: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    statuses: list[dict] = []
    retried: set[int] = set()
    with ws:
        while True:
            try:
                m = ws.recv(timeout=timeout)
            except Exception:  # the server closed at the end of the run
                break
            if isinstance(m, str):
                op = json.loads(m)
                if op["op"] == "status":
                    statuses.append(op)
                    unknown = UNKNOWN_CHANNEL.fullmatch(op.get("message", ""))
                    if unknown and int(unknown.group(1)) in channels and int(unknown.group(1)) not in retried:
                        # the SDK's race (module doc): the channel is known a moment later
                        retried.add(cid := int(unknown.group(1)))
                        time.sleep(0.01)
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": cid, "channelId": cid}]}))
                if op["op"] == "advertise":
                    new = [c for c in op["channels"] if c["id"] not in channels]
                    for c in new:
                        channels[c["id"]] = c
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in new]}))
            elif m[0] == 1:  # message data: opcode, subscription id, log time, payload
                _op, sub, ns = struct.unpack_from("<BIQ", m)
                got[channels[sub]["topic"]].append((ns, bytes(m[13:])))
    return {"channels": channels, "got": got, "statuses": statuses}


def log_messages(log: Path) -> dict[str, dict[bytes, int]]:
    """topic -> payload -> log time [ns] of an MCAP log."""
    by: dict[str, dict[bytes, int]] = defaultdict(dict)
    with open(log, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            by[ch.topic][m.data] = m.log_time
    return by
