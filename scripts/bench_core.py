#!/usr/bin/env python
"""CPU cost of the pure loop core (rig.loop.core) per DAQ sample, without bus or log: the
received frames of the golden log (tests/golden/replay_I_random.mcap), decoded once, fed to
`LoopCore.on_frame` again and again (a 20 s profile, so the core stays in RUN), and the time
from a sample's first frame to the Output that answers it (law, estimator, encoding the three
command frames).

Prints median and p99 per sample [us] over every answered sample and the median of the
repetitions' means; the baseline beside them is the figure measured for the loop core before
it was made pure (issue 14; docs/loop-core.md: same machine, same input).

    .venv/bin/python scripts/bench_core.py [--controller I] [--reps 7] [--json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import can

from rig.logs.mcaplog import read_log
from rig.loop import rt
from rig.loop.run import RunConfig, build_core
from rig.wire.codec import Codec

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden" / "replay_I_random.mcap"
BASELINE_MEAN_US = {"I": 68.0}
"""Mean per sample of the former core (on_frame + on_sample + the shell's three encoders),
docs/loop-core.md."""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="I", help="controller (default I)")
    ap.add_argument("--reps", type=int, default=7, help="repetitions (default 7)")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args()
    data = read_log(GOLDEN)
    cfg = dict(data.config["config"], inject=(), duration=20.0, rate=500.0, controller=args.controller, log=None)
    codec = Codec()
    msgs = [can.Message(arbitration_id=f.arbitration_id, data=f.data, timestamp=f.timestamp, is_extended_id=False)
            for f in data.frames if f.direction == "rx"]
    frames = [fr for fr in (codec.decode(m) for m in msgs) if fr is not None]
    per_sample: list[float] = []
    means: list[float] = []
    clock = time.perf_counter
    for _ in range(args.reps):
        core, _profile, _controls = build_core(RunConfig(**cfg), Codec())
        core.start(0.0)
        rep: list[float] = []
        t_first: float | None = None
        with rt.no_gc():  # as the loop runs (rig.loop.shell)
            for k in range(6):
                for i, fr in enumerate(frames):
                    t0 = clock()
                    if t_first is None:
                        t_first = t0
                    out = core.on_frame(fr, (k * len(frames) + i) * 1e-4)
                    if out.command is not None:
                        rep.append(clock() - t_first)
                        t_first = None
        per_sample += rep
        means.append(sum(rep) / len(rep))
    xs = sorted(per_sample)
    result = {"controller": args.controller, "samples": len(xs), "reps": args.reps,
              "median_us": round(statistics.median(xs) * 1e6, 1),
              "p99_us": round(xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e6, 1),
              "mean_of_reps_median_us": round(statistics.median(means) * 1e6, 1),
              "baseline_mean_us": BASELINE_MEAN_US.get(args.controller)}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"loop core, controller {args.controller}: {result['samples']} samples, per sample median "
              f"{result['median_us']} us, p99 {result['p99_us']} us, mean (median of {args.reps} reps) "
              f"{result['mean_of_reps_median_us']} us; baseline mean {result['baseline_mean_us']} us", file=sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
