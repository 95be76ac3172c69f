#!/usr/bin/env python
"""Round-trip latency of the virtual bus against python-can-remote's websocket bridge.

Two processes: this one sends a frame 1000 times a second (``--rate``) and waits for the
echo process to send it back; the round trip is measured with ``time.perf_counter``.
The same pattern then runs over ``python -m can_remote -i virtual -c 0 -H 127.0.0.1``
(started here on a free loopback port). Targets (issue 3): p50 <= 30 us, p99 <= 150 us,
p50 at least 10x better than the bridge.

    .venv/bin/python scripts/bench_bus.py [--count 2000] [--rate 1000] [--json]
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
from rig.bus import open_bus  # noqa: E402
from rig.errors import BusError  # noqa: E402

PING, PONG, STOP = 0x100, 0x101, 0x102
TARGET_P50_US, TARGET_P99_US, TARGET_RATIO = 30.0, 150.0, 10.0


SPIN = False  # --pacing spin: busy-wait for the next send instead of sleeping


def _wait_until(t: float) -> None:
    """Pace the sender: sleep (default) or busy-wait until perf_counter() reaches t."""
    if SPIN:
        while time.perf_counter() < t:
            pass
        return
    delay = t - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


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


def _start_echo(spec: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, __file__, "--echo", spec], stdout=subprocess.PIPE, text=True
    )
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        proc.wait()
        raise BusError(f"echo process on {spec} did not start")
    return proc


def round_trips(spec: str, count: int, rate_hz: float, warmup: int = 200) -> dict:
    """Latencies [s] of ``count`` paced round trips on ``spec`` (plus ``warmup`` unpaced)."""
    bus = open_bus(spec)
    proc = None
    try:
        proc = _start_echo(spec)
        period = 1.0 / rate_hz
        lat = np.empty(count)
        lost = 0
        frame = can.Message(arbitration_id=PING, data=bytes(8), is_extended_id=False)
        t_next = time.perf_counter()
        for i in range(-warmup, count):
            if i >= 0:
                t_next += period
                _wait_until(t_next)
            tag = (i % (1 << 32)).to_bytes(4, "little")
            frame.data = bytearray(tag + bytes(4))
            t0 = time.perf_counter()
            bus.send(frame)
            while True:
                msg = bus.recv(1.0)
                if msg is None:
                    lost += 1
                    break
                if msg.arbitration_id == PONG and bytes(msg.data[:4]) == tag:
                    break
            t1 = time.perf_counter()
            if i >= 0:
                lat[i] = t1 - t0 if msg is not None else np.nan
            if i % 500 == 0 and i >= 0:
                print(f"  {spec}: {i}/{count}", file=sys.stderr)
        bus.send(can.Message(arbitration_id=STOP, data=b"", is_extended_id=False))
        proc.wait(5)
        return _summary(spec, lat * 1e6, count, lost)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        bus.shutdown()


FLOOR_ECHO = """
import os, socket, sys
s = socket.socket(fileno=int(sys.argv[1]))
while True:
    d = s.recv(64)
    if d == b"q":
        break
    s.send(d)
"""


def floor(count: int, rate_hz: float, warmup: int = 200) -> dict:
    """Machine floor: raw Unix datagram socketpair ping-pong, same pacing, no python-can."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    proc = subprocess.Popen([sys.executable, "-c", FLOOR_ECHO, str(b.fileno())],
                            pass_fds=[b.fileno()])
    b.close()
    try:
        lat = np.empty(count)
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for i in range(-warmup, count):
            if i >= 0:
                t_next += period
                _wait_until(t_next)
            t0 = time.perf_counter()
            a.send(b"12345678")
            a.recv(64)
            if i >= 0:
                lat[i] = time.perf_counter() - t0
        a.send(b"q")
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        a.close()
    return _summary("raw socketpair (floor)", lat * 1e6, count, 0)


def _summary(name: str, lat_us: np.ndarray, count: int, lost: int) -> dict:
    good = lat_us[~np.isnan(lat_us)]
    return {
        "bus": name,
        "count": count,
        "lost": lost,
        "p50_us": float(np.percentile(good, 50)),
        "p99_us": float(np.percentile(good, 99)),
        "max_us": float(good.max()),
        "mean_us": float(good.mean()),
    }


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bridge(count: int, rate_hz: float) -> dict:
    """The same round trips over a python-can-remote server on a loopback port."""
    port = _free_port()
    log = open(os.devnull, "w")
    server = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0",
         "-H", "127.0.0.1", "-p", str(port)],
        stdout=log, stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 15.0
        while True:
            if server.poll() is not None:
                raise BusError(f"can_remote server exited with status {server.returncode}")
            try:
                socket.create_connection(("127.0.0.1", port), 0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise BusError("can_remote server did not listen within 15 s") from None
                time.sleep(0.1)
        return round_trips(f"remote:ws://127.0.0.1:{port}/", count, rate_hz)
    finally:
        server.terminate()
        try:
            server.wait(5)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=2000, help="paced round trips per bus")
    parser.add_argument("--rate", type=float, default=1000.0, help="round trips per second")
    parser.add_argument("--bus", default=None, help="our bus spec (default rigvbus:<fresh>)")
    parser.add_argument("--no-bridge", action="store_true", help="skip python-can-remote")
    parser.add_argument("--pacing", choices=("sleep", "spin"), default="sleep",
                        help="how the sender waits between round trips (spin keeps its CPU busy)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--echo", metavar="SPEC", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        return echo(args.echo)
    global SPIN
    SPIN = args.pacing == "spin"
    if args.count < 10 or args.rate <= 0:
        parser.error("--count must be >= 10 and --rate > 0")
    spec = args.bus or f"rigvbus:bench-{uuid.uuid4().hex[:8]}"
    try:
        ours = round_trips(spec, args.count, args.rate)
    except BusError as exc:
        print(f"bench_bus: error: {exc}", file=sys.stderr)
        return 1
    result: dict = {"ours": ours, "bridge": None, "bridge_error": None,
                    "floor": floor(args.count, args.rate), "load_avg_1min": os.getloadavg()[0]}
    if not args.no_bridge:
        try:
            result["bridge"] = bridge(args.count, args.rate)
        except (BusError, OSError) as exc:
            result["bridge_error"] = str(exc)
            print(f"bench_bus: bridge unavailable: {exc}", file=sys.stderr)
    ratio = result["bridge"]["p50_us"] / ours["p50_us"] if result["bridge"] else None
    result["ratio_p50"] = ratio
    result["targets"] = {
        "p50_le_30us": ours["p50_us"] <= TARGET_P50_US,
        "p99_le_150us": ours["p99_us"] <= TARGET_P99_US,
        "ratio_ge_10": None if ratio is None else ratio >= TARGET_RATIO,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"round trip at {args.rate:g}/s, {args.count} trips per bus, "
          f"load average {result['load_avg_1min']:.2f} on {os.cpu_count()} CPUs")
    print(f"{'bus':<40} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'lost':>5}")
    for row in (ours, result["bridge"], result["floor"]):
        if row:
            print(f"{row['bus']:<40} {row['p50_us']:8.1f} {row['p99_us']:8.1f} "
                  f"{row['max_us']:9.1f} {row['lost']:5d}")
    if result["bridge_error"]:
        print(f"bridge: not measured ({result['bridge_error']})")
    if ratio is not None:
        print(f"bridge p50 / ours p50 = {ratio:.1f}x (target >= {TARGET_RATIO:g}x)")
    print(f"targets: p50 <= {TARGET_P50_US:g} us: {result['targets']['p50_le_30us']}, "
          f"p99 <= {TARGET_P99_US:g} us: {result['targets']['p99_le_150us']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
