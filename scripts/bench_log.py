"""Logging cost per loop tick (JSON encoding + write), before and after compression.

One tick is what the loop logs for a DAQ sample: 5 DAQ frames received, 3 command frames
sent, /rig/sample, /rig/command, /rig/force, /rig/estimate (and a status record every other
tick), held while the sample is pending and written by ``commit()`` (rig.loop.shell). The records
are taken from the golden log (tests/golden/replay_I_random.mcap), replayed for N ticks, and
timed per tick with perf_counter and with the thread's CPU time (p50, p99, max [us]; on a
loaded machine the wall figures are dominated by preemption, the CPU figures are not) for:

- ``before``: the writer before zstd (in the loop's thread, no compression, 16 KiB chunks),
- ``inline-zstd``: zstd chunks written in the loop's thread,
- ``process-zstd``: what `rig run` uses: records piped to the writer process (rig.logs.writer).

    python scripts/bench_log.py [--ticks 20000] [--json]

Also prints the log size per second of run [MB/s] for each.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rig.logs.mcaplog import McapLog, read_log

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden" / "replay_I_random.mcap"
RATE = 500.0


def ticks_from_golden():
    data = read_log(GOLDEN)
    rx = [f for f in data.frames if f.direction == "rx"]
    tx = [f for f in data.frames if f.direction == "tx"]
    samples = [r for _, r in data.topic("sample")]
    commands = [r for _, r in data.topic("command") if r.get("kind") == "sample"]
    forces = [r for _, r in data.topic("force")] or [{"sample": 0, "FL": 0.0, "FR": 0.0, "RL": 0.0, "RR": 0.0}]
    estimates = [r for _, r in data.topic("estimate")] or [{"sample": 0}]
    status = [r for _, r in data.topic("status")]
    return rx, tx, samples, commands, forces, estimates, status


def run(kind: str, n: int, parts) -> dict:
    rx, tx, samples, commands, forces, estimates, status = parts
    opts = {"before": {"compression": "none", "chunk_size": 16 * 1024},
            "inline-zstd": {}, "process-zstd": {"process": True}}[kind]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        t0 = time.time()
        log = McapLog(path, "rigvbus:bench", {"controller": "I"}, start_time=t0, **opts)
        costs, cpu = [], []
        pc = time.perf_counter
        tt = time.thread_time
        for k in range(n):
            t = t0 + k / RATE
            log.defer = True
            start, start_cpu = pc(), tt()
            for j in range(5):
                f = rx[(5 * k + j) % len(rx)]
                log.frame(t, f.arbitration_id, f.data, "rx", timestamp=t)
            for j in range(3):
                f = tx[(3 * k + j) % len(tx)]
                log.frame(t, f.arbitration_id, f.data, "tx")
            log.write("sample", t, samples[k % len(samples)])
            log.write("command", t, commands[k % len(commands)])
            log.write("force", t, forces[k % len(forces)])
            log.write("estimate", t, estimates[k % len(estimates)])
            if status and k % 2 == 0:
                log.write("status", t, status[k % len(status)])
            log.commit()
            costs.append(pc() - start)
            cpu.append(tt() - start_cpu)
        log.close(summary={"exit_reason": "completed"}, t=t0 + n / RATE)
        size = path.stat().st_size
    xs, cs = sorted(costs), sorted(cpu)

    def q(v, p):
        return round(v[min(len(v) - 1, int(p * len(v)))] * 1e6, 1)

    return {"kind": kind, "ticks": n, "p50_us": q(xs, 0.50), "p99_us": q(xs, 0.99),
            "max_us": round(xs[-1] * 1e6, 1), "cpu_p50_us": q(cs, 0.50), "cpu_p99_us": q(cs, 0.99),
            "cpu_max_us": round(cs[-1] * 1e6, 1), "mb_per_s": round(size / 1e6 / (n / RATE), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description="logging cost per tick, before and after compression")
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    parts = ticks_from_golden()
    rows = [run(kind, args.ticks, parts) for kind in ("before", "inline-zstd", "process-zstd")]
    if args.json:
        print(json.dumps({"rows": rows}))
        return
    print(f"{'writer':14} {'ticks':>7} {'p50 [us]':>9} {'p99 [us]':>9} {'max [us]':>9} "
          f"{'cpu p50':>8} {'cpu p99':>8} {'cpu max':>8} {'MB/s':>7}")
    for r in rows:
        print(f"{r['kind']:14} {r['ticks']:7d} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {r['max_us']:9.1f} "
              f"{r['cpu_p50_us']:8.1f} {r['cpu_p99_us']:8.1f} {r['cpu_max_us']:8.1f} {r['mb_per_s']:7.3f}")
    print("wall: perf_counter per tick (includes preemption by other processes); cpu: the "
          "loop thread's CPU time per tick (time.thread_time) [us]")


if __name__ == "__main__":
    main()
