#!/usr/bin/env python
"""Round-trip latency of the virtual bus against python-can-remote's websocket bridge.

Two processes per bus: this one sends a frame 1000 times a second (``--rate``) and waits for
an echo process to send it back; the round trip is timed with ``time.perf_counter``. In the
same run the same pattern goes over ``python -m can_remote -i virtual -c 0 -H 127.0.0.1``
(started here on a free loopback port) and over a raw Unix socketpair (the machine's floor:
no python-can at all). The buses take turns in blocks of ``--block`` trips, so a change in
the machine's load hits all of them alike. Targets (issue 3): p50 <= 30 us, p99 <= 150 us,
p50 at least 10x better than the bridge.

    .venv/bin/python scripts/bench_bus.py [--count 3000] [--rate 1000] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rig.bus import open_bus
from rig.errors import BusError

PING, PONG, STOP = 0x100, 0x101, 0x102
TARGET_P50_US, TARGET_P99_US, TARGET_RATIO = 30.0, 150.0, 10.0
FLOOR_ECHO = """
import socket, sys
s = socket.socket(fileno=int(sys.argv[1]))
while (d := s.recv(64)) != b"q":
    s.send(d)
"""


def echo(spec: str) -> int:
    """Echo process: send every PING back as PONG with the same data until STOP."""
    bus = open_bus(spec)
    try:
        print("ready", flush=True)
        while True:
            msg = bus.recv(1.0)
            if msg is None:
                continue
            if msg.arbitration_id == PING:
                msg.arbitration_id = PONG  # send the received frame back as is
                bus.send(msg)
            elif msg.arbitration_id == STOP:
                return 0
    finally:
        bus.shutdown()


class BusPinger:
    """Round trips over a python-can bus to an echo process (``--echo SPEC``)."""

    def __init__(self, spec: str, name: str | None = None, native: bool | None = None):
        """``native``: rigvbus only, both ends on the C fast path (True) or the Python path."""
        self.name = name or spec
        self.lost = 0
        self._i = 0
        env = dict(os.environ)
        if native is None:
            self.bus = open_bus(spec)
        else:
            self.bus = open_bus(spec, native=native)
            env["RIGVBUS_NATIVE"] = "1" if native else "0"
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--echo", spec], stdout=subprocess.PIPE, text=True, env=env
        )
        if self.proc.stdout.readline().strip() != "ready":
            self.close()
            raise BusError(f"echo process on {spec} did not start")
        self.frame = can.Message(arbitration_id=PING, data=bytes(8), is_extended_id=False)

    def trip(self) -> float:
        """One round trip [s] (nan if the echo did not come back within 1 s)."""
        self._i += 1
        tag = self._i.to_bytes(8, "little")
        self.frame.data = bytearray(tag)
        bus = self.bus
        t0 = time.perf_counter()
        bus.send(self.frame)
        while True:
            msg = bus.recv(1.0)
            if msg is None:
                self.lost += 1
                return float("nan")
            if msg.arbitration_id == PONG and msg.data == tag:
                return time.perf_counter() - t0

    def close(self) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=STOP, is_extended_id=False))
            self.proc.wait(5)
        except (can.CanError, subprocess.TimeoutExpired):
            pass
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.bus.shutdown()


class FloorPinger:
    """Round trips over a raw Unix datagram socketpair: what this machine allows at best."""

    name = "raw socketpair (floor)"
    lost = 0

    def __init__(self):
        self.sock, peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.proc = subprocess.Popen([sys.executable, "-c", FLOOR_ECHO, str(peer.fileno())],
                                     pass_fds=[peer.fileno()])
        peer.close()

    def trip(self) -> float:
        t0 = time.perf_counter()
        self.sock.send(b"12345678")
        self.sock.recv(64)
        return time.perf_counter() - t0

    def close(self) -> None:
        try:
            self.sock.send(b"q")
            self.proc.wait(5)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.sock.close()


class Bridge:
    """A python-can-remote server (virtual backend) on a free loopback port."""

    def __init__(self):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0",
             "-H", "127.0.0.1", "-p", str(self.port)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 15.0
        while True:
            if self.proc.poll() is not None:
                raise BusError(f"can_remote server exited with status {self.proc.returncode}")
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                return
            except OSError:
                if time.monotonic() > deadline:
                    self.close()
                    raise BusError("can_remote server did not listen within 15 s") from None
                time.sleep(0.1)

    @property
    def spec(self) -> str:
        return f"remote:ws://127.0.0.1:{self.port}/"

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _wait_until(t: float, spin: bool) -> None:
    """Pace the sender: sleep (default) or busy-wait until perf_counter() reaches t."""
    if spin:
        while time.perf_counter() < t:
            pass
        return
    delay = t - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


def measure(pingers: list, count: int, rate_hz: float, block: int, spin: bool,
            warmup: int = 200) -> dict[str, np.ndarray]:
    """Paced round trips [us], ``count`` per pinger, taking turns in blocks."""
    lat = {p.name: [] for p in pingers}
    for p in pingers:
        for _ in range(warmup):
            p.trip()
    period = 1.0 / rate_hz
    done = 0
    while done < count:
        n = min(block, count - done)
        for p in pingers:
            t_next = time.perf_counter()
            for _ in range(n):
                t_next += period
                _wait_until(t_next, spin)
                lat[p.name].append(p.trip())
        done += n
        print(f"  {done}/{count} round trips per bus", file=sys.stderr)
    return {k: np.array(v) * 1e6 for k, v in lat.items()}


def summary(name: str, lat_us: np.ndarray, lost: int) -> dict:
    good = lat_us[~np.isnan(lat_us)]
    return {
        "bus": name,
        "count": int(lat_us.size),
        "lost": lost,
        "p50_us": float(np.percentile(good, 50)),
        "p99_us": float(np.percentile(good, 99)),
        "max_us": float(good.max()),
        "mean_us": float(good.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=3000, help="paced round trips per bus")
    parser.add_argument("--rate", type=float, default=1000.0, help="round trips per second")
    parser.add_argument("--block", type=int, default=250, help="trips per turn of each bus")
    parser.add_argument("--bus", default=None, help="our bus spec (default rigvbus:<fresh>)")
    parser.add_argument("--no-bridge", action="store_true", help="skip python-can-remote")
    parser.add_argument("--no-python-path", action="store_true",
                        help="skip rigvbus's pure-Python path (the baseline of its C fast path)")
    parser.add_argument("--pacing", choices=("sleep", "spin"), default="sleep",
                        help="how the sender waits between round trips (spin keeps its CPU busy)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--echo", metavar="SPEC", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        return echo(args.echo)
    if args.count < 10 or args.rate <= 0 or args.block < 1:
        parser.error("--count must be >= 10, --rate > 0, --block >= 1")
    spec = args.bus or f"rigvbus:bench-{uuid.uuid4().hex[:8]}"
    bridge, pingers, bridge_error = None, [], None
    try:
        rigvbus = spec.startswith("rigvbus:")
        try:
            if rigvbus:
                first = BusPinger(spec, f"{spec} (native)", native=True)
                pingers.append(first)
                if not first.bus.native:
                    print("bench_bus: rig.bus._ring is not built: 'native' is the Python path",
                          file=sys.stderr)
            else:
                pingers.append(BusPinger(spec))
        except BusError as exc:
            print(f"bench_bus: error: {exc}", file=sys.stderr)
            return 1
        python_path = None
        if rigvbus and not args.no_python_path:
            # its own channel: two echo processes on one channel would both answer every ping
            python_path = BusPinger(f"{spec}-py", f"{spec}-py (Python path)", native=False)
            pingers.append(python_path)
        if not args.no_bridge:
            try:
                bridge = Bridge()
                pingers.append(BusPinger(bridge.spec, "python-can-remote bridge"))
            except (BusError, OSError) as exc:
                bridge_error = str(exc)
                print(f"bench_bus: bridge unavailable: {exc}", file=sys.stderr)
        pingers.append(FloorPinger())
        lat = measure(pingers, args.count, args.rate, args.block, args.pacing == "spin")
        rows = [summary(p.name, lat[p.name], p.lost) for p in pingers]
    finally:
        for p in pingers:
            p.close()
        if bridge is not None:
            bridge.close()
    ours = rows[0]
    by_name = dict(zip((p.name for p in pingers), rows))
    bridge_row = by_name.get("python-can-remote bridge")
    python_row = by_name.get(python_path.name) if python_path is not None else None
    floor_row = rows[-1]
    ratio = bridge_row["p50_us"] / ours["p50_us"] if bridge_row else None
    result = {
        "ours": ours, "python_path": python_row, "bridge": bridge_row,
        "bridge_error": bridge_error, "floor": floor_row,
        "ratio_p50": ratio, "rate_hz": args.rate, "pacing": args.pacing,
        "load_avg_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
        "targets": {
            "p50_le_30us": ours["p50_us"] <= TARGET_P50_US,
            "p99_le_150us": ours["p99_us"] <= TARGET_P99_US,
            "ratio_ge_10": None if ratio is None else ratio >= TARGET_RATIO,
        },
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"round trip at {args.rate:g}/s, {args.count} trips per bus in blocks of "
          f"{args.block}, load average {result['load_avg_1min']:.2f} on {os.cpu_count()} CPUs")
    print(f"{'bus':<44} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'lost':>5}")
    for row in rows:
        print(f"{row['bus']:<44} {row['p50_us']:8.1f} {row['p99_us']:8.1f} "
              f"{row['max_us']:9.1f} {row['lost']:5d}")
    if bridge_error:
        print(f"bridge: not measured ({bridge_error})")
    if ratio is not None:
        print(f"bridge p50 / ours p50 = {ratio:.1f}x (target >= {TARGET_RATIO:g}x)")
    print(f"targets: p50 <= {TARGET_P50_US:g} us: {result['targets']['p50_le_30us']}, "
          f"p99 <= {TARGET_P99_US:g} us: {result['targets']['p99_le_150us']}; "
          f"ours / floor p50 = {ours['p50_us'] / floor_row['p50_us']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
