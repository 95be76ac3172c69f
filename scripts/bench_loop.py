#!/usr/bin/env python
"""Real-time loop benchmark: a `rig run --clock realtime` against a `rig plant --clock
realtime` on the same machine, at 500 Hz and at 1 kHz, and the latency figures.

Prints per rate: sample-to-command latency p50 / p99 / max [us], measured two ways
(loop: the sample's last DAQ frame read -> RIG_DAMPER_CMD sent; bus: the frame's bus time
stamp at the plant's send -> RIG_DAMPER_CMD sent), deadline misses (latency > period),
missed periods and skipped samples, and what the real-time setup could do (affinity,
SCHED_FIFO). The DBC is sized for 500 Hz on classic CAN at 1 Mbit/s (`rig busload`): the
1 kHz figures are for the virtual bus only; a classic 1 Mbit/s bus cannot carry 1 kHz.

    .venv/bin/python scripts/bench_loop.py [--duration 60] [--rates 500,1000] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys

from rig.loop.run import RunConfig, execute


def bench(rate: float, duration: float, controller: str, plant_rt: bool, timeout: int) -> dict:
    s = execute(RunConfig(controller=controller, profile="random", duration=duration, clock="realtime",
                          rate=rate, log=None, start_timeout=20.0, plant_rt=plant_rt, sensor_timeout=timeout))
    periods = s["samples"] + s["missed_periods"]
    return {
        "rate_hz": rate, "duration_s": duration, "exit_reason": s["exit_reason"],
        "samples": s["samples"], "latency_loop_us": s["latency"], "latency_bus_us": s["bus_latency"],
        "deadline_misses": s["deadline_misses"], "missed_periods": s["missed_periods"],
        "skipped_samples": s["frames"]["skipped_samples"],
        "misses_per_1e4": round(1e4 * s["deadline_misses"] / max(periods, 1), 2),
        "dropped": s["frames"]["dropped"]["total"], "realtime": s["realtime"],
        "bus": "virtual (rigvbus)" + ("" if rate <= 500 else "; classic 1 Mbit/s CAN cannot carry this rate"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per rate (default 60)")
    ap.add_argument("--rates", default="500,1000", help="comma-separated loop rates [Hz] (default 500,1000)")
    ap.add_argument("--controller", default="I", help="control law (default I)")
    ap.add_argument("--no-plant-rt", action="store_true",
                    help="leave the plant under the normal scheduler (default: its own CPU, SCHED_FIFO 40)")
    ap.add_argument("--sensor-timeout", type=int, default=100, metavar="N",
                    help="missed samples before SAFE (default 100: count plant hiccups, don't stop on them)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = []
    for rate in (float(r) for r in args.rates.split(",")):
        print(f"bench_loop: {args.duration:g} s real time at {rate:g} Hz ...", file=sys.stderr, flush=True)
        r = bench(rate, args.duration, args.controller, not args.no_plant_rt, args.sensor_timeout)
        results.append(r)
        if not args.json:
            lo, lb = r["latency_loop_us"], r["latency_bus_us"]
            print(f"{rate:6g} Hz: loop latency p50 {lo['p50_us']} us, p99 {lo['p99_us']} us, max {lo['max_us']} us; "
                  f"bus->cmd p50 {lb['p50_us']} us, p99 {lb['p99_us']} us, max {lb['max_us']} us; "
                  f"deadline misses {r['deadline_misses']} of {r['samples']} ({r['misses_per_1e4']} per 1e4), "
                  f"missed periods {r['missed_periods']}, skipped samples {r['skipped_samples']}, "
                  f"exit {r['exit_reason']}  [{r['bus']}]", flush=True)
            rtd = r["realtime"]
            print(f"        loop: CPU {rtd.get('cpu')}, SCHED_FIFO {rtd.get('sched_fifo_priority')}; "
                  f"plant: {rtd.get('plant', 'normal scheduler')}")
            for notice in rtd.get("notices", []):
                print(f"        notice: {notice}")
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
