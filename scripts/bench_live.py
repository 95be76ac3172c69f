"""The live view's cost on the real-time loop: `rig run --clock realtime` with `--live` and a
Foxglove client subscribed to every channel, against the same run without `--live`,
alternating (with, without, with, ...) --pairs times; the loop's sample-to-command latency p99
of each run (its --json summary) and the medians of the two sets compared.

    python scripts/bench_live.py [--pairs 3] [--duration 10] [--json]

Run-to-run p99 varies by more than 10 % on a loaded 2-core machine: read the medians.
"""
from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

RIG = [sys.executable, "-m", "rig.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client(port: int, stop: threading.Event, counts: dict) -> None:
    """Subscribe to every channel and read until the server closes."""
    from websockets.sync.client import connect

    ws = None
    while not stop.is_set() and ws is None:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2,
                         max_size=None)
        except OSError:
            time.sleep(0.05)
    if ws is None:
        return
    with ws:
        while True:
            try:
                m = ws.recv(timeout=30)
            except Exception:
                return
            if isinstance(m, str):
                op = json.loads(m)
                if op["op"] == "advertise":
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in op["channels"]]}))
            elif m[0] == 1:
                counts["messages"] = counts.get("messages", 0) + 1


def one_run(live: bool, duration: float, tmp: Path) -> dict:
    cmd = [*RIG, "run", "--clock", "realtime", "--duration", str(duration), "--log",
           str(tmp / f"run-{'live' if live else 'plain'}.mcap"), "--json"]
    counts: dict = {}
    stop = threading.Event()
    thread = None
    if live:
        port = free_port()
        cmd += ["--live", "--live-port", str(port)]
        thread = threading.Thread(target=client, args=(port, stop, counts), daemon=True)
        thread.start()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=duration * 10 + 120)
    stop.set()
    if thread is not None:
        thread.join(30)
    if done.returncode != 0:
        raise SystemExit(f"bench_live: rig run failed: {done.stderr.strip().splitlines()[-1:]}")
    s = json.loads(done.stdout)
    return {"live": live, "p99_us": s["latency"]["p99_us"], "p50_us": s["latency"]["p50_us"],
            "deadline_misses": s["deadline_misses"], "client_messages": counts.get("messages", 0)}


def main() -> None:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.pairs):
            for live in (True, False):
                r = one_run(live, args.duration, Path(tmp))
                runs.append(r)
                if not args.json:
                    print(f"{'live + client' if live else 'no live':14} p50 {r['p50_us']:7.1f} us  "
                          f"p99 {r['p99_us']:7.1f} us  deadline misses {r['deadline_misses']:4d}  "
                          f"client messages {r['client_messages']}", file=sys.stderr, flush=True)
    with_live = statistics.median(r["p99_us"] for r in runs if r["live"])
    without = statistics.median(r["p99_us"] for r in runs if not r["live"])
    out = {"runs": runs, "median_p99_live_us": with_live, "median_p99_plain_us": without,
           "rise_pct": round(100.0 * (with_live - without) / without, 1)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"median p99: live + client {with_live:.1f} us, without {without:.1f} us "
              f"({out['rise_pct']:+.1f} %)")


if __name__ == "__main__":
    main()
