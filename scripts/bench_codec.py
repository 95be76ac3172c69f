#!/usr/bin/env python
"""Codec benchmark: per-frame cost of decode + E2E check and of encode + protect (rig.wire.codec),
against plain cantools Message.decode / Message.encode in the same run (issue 3 target:
<= 5 us each).

Each call is timed on its own (perf_counter_ns, timer overhead subtracted) for p50/p99; the
mean comes from timing the whole batch. Frames cycle over every message of the DBC (or the one
given by --message) with consecutive counters, so every decode is accepted.

    .venv/bin/python scripts/bench_codec.py            # table
    .venv/bin/python scripts/bench_codec.py --json
"""
from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import can

from rig import DBC_PATH
from rig.wire import protection
from rig.wire.codec import COUNTER_SIGNAL, CRC_SIGNAL, UNIT_FACTORS, Codec

TARGET_US = 5.0


def _sample_values(codec: Codec, name: str) -> dict[str, float]:
    """Mid-range SI values for every payload signal of ``name``."""
    values = {}
    for signal in codec.message(name).signals:
        if signal.name in (COUNTER_SIGNAL, CRC_SIGNAL):
            continue
        lo, hi = codec.signal_range(name, signal.name)
        values[signal.name] = lo + 0.37 * (hi - lo) if signal.unit else int(lo)
    return values


def _timer_overhead_ns(n: int = 20000) -> int:
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        samples.append(clock() - t0)
    return int(statistics.median(samples))


def _measure(fn, args: list[tuple], overhead_ns: int) -> dict[str, float]:
    """Per-call p50/p99 (individually timed) and batch mean of ``fn(*a)`` over ``args`` [us]."""
    clock = time.perf_counter_ns
    for a in args:  # warm-up (a whole pass, so counters stay in order)
        fn(*a)
    gc.collect()
    gc.disable()
    try:
        t_start = clock()
        for a in args:
            fn(*a)
        batch = clock() - t_start
        samples = []
        append = samples.append
        for a in args:
            t0 = clock()
            fn(*a)
            append(clock() - t0)
    finally:
        gc.enable()
    samples.sort()
    n = len(samples)
    per = [max(0, s - overhead_ns) / 1e3 for s in (samples[n // 2], samples[min(n - 1, int(0.99 * n))])]
    return {"p50_us": per[0], "p99_us": per[1], "mean_us": batch / n / 1e3, "n": n}


def run(n: int = 20000, message: str | None = None, dbc_path: Path = DBC_PATH) -> dict:
    """Run every contender; returns {"rows": {label: stats}, ...}."""
    tx = Codec(dbc_path)
    names = [message] if message else tx.names
    for name in names:
        tx.message(name)  # raises CodecError on an unknown name
    values = {name: _sample_values(tx, name) for name in names}
    frames = {name: [tx.encode(name, values[name], counter=c) for c in range(16)] for name in names}
    objects = {name: tx.message(name) for name in names}
    objects_by_id = {m.frame_id: m for m in objects.values()}
    unit_values = {}
    for name in names:
        uv = {COUNTER_SIGNAL: 3, CRC_SIGNAL: 0}
        for sig, v in values[name].items():
            uv[sig] = v / UNIT_FACTORS[objects[name].get_signal_by_name(sig).unit or ""][0]
        unit_values[name] = uv
    crc_index = {name: protection.crc_byte_index(objects[name].get_signal_by_name(CRC_SIGNAL), objects[name].length)
                 for name in names}

    block = 16 * len(names)  # whole counter cycles per message: each pass replays in order
    n = max(block, -(-n // block) * block)
    seq = [names[k % len(names)] for k in range(n)]
    visits = dict.fromkeys(names, 0)
    rx_msgs = []
    for name in seq:
        rx_msgs.append(frames[name][visits[name] % 16])
        visits[name] += 1
    now = 0.0

    rx = Codec(dbc_path)
    rx_now = Codec(dbc_path)

    def naive_encode(name):
        m = objects[name]
        data = bytearray(m.encode(unit_values[name], strict=False))
        protection.protect(m.frame_id, data, crc_index[name])
        return can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False)

    overhead = _timer_overhead_ns()
    rows = {
        "codec.decode (E2E check, SI)": _measure(rx.decode, [(m,) for m in rx_msgs], overhead),
        "codec.decode with stale check": _measure(rx_now.decode, [(m, now) for m in rx_msgs], overhead),
        "cantools Message.decode": _measure(
            lambda m: objects_by_id[m.arbitration_id].decode(m.data), [(m,) for m in rx_msgs], overhead),
        "codec.encode (protect, SI)": _measure(tx.encode, [(name, values[name]) for name in seq], overhead),
        "cantools Message.encode(strict=False)": _measure(
            lambda name: objects[name].encode(unit_values[name], strict=False), [(name,) for name in seq], overhead),
        "cantools encode + naive E2E + can.Message": _measure(naive_encode, [(name,) for name in seq], overhead),
    }
    drops = sum(rx.drops.values()) + sum(rx_now.drops.values())
    return {"messages": names, "n": n, "timer_overhead_ns": overhead, "target_us": TARGET_US,
            "drops_during_run": drops, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=20000, help="frames per contender (default %(default)s)")
    parser.add_argument("--message", default=None, help="one message name (default: every message, round robin)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    from rig.errors import RigError

    try:
        print("bench_codec: measuring ...", file=sys.stderr)
        result = run(args.n, args.message)
    except RigError as exc:
        print(f"bench_codec: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    label = args.message or f"all {len(result['messages'])} messages, round robin"
    print(f"codec benchmark ({label}, {result['n']} frames each, timer overhead {result['timer_overhead_ns']} ns subtracted)")
    print(f"{'contender':<44} {'p50 us':>7} {'p99 us':>7} {'mean us':>8}")
    for name, row in result["rows"].items():
        mark = ""
        if name.startswith("codec."):
            mark = "  ok" if row["p50_us"] <= TARGET_US else f"  over {TARGET_US:g} us"
        print(f"{name:<44} {row['p50_us']:>7.2f} {row['p99_us']:>7.2f} {row['mean_us']:>8.2f}{mark}")
    if result["drops_during_run"]:
        print(f"warning: {result['drops_during_run']} frames dropped during the run", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
