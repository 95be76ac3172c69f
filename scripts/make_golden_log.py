#!/usr/bin/env python
"""Record the small golden run logs the replay test uses (tests/golden/).

replay_I_random.mcap: a 2 s random drive, controller I, quarter plant, lockstep, 100 Hz (small
file); replay_faults.mcap: 1 s of controller II with corrupted frames (incomplete samples,
flushes) and a 3-sample dropout (missed periods). Re-record them when a control law or the
estimator changes on purpose:

    .venv/bin/python scripts/make_golden_log.py
"""
from __future__ import annotations

import sys
from pathlib import Path

from rig.loop.run import RunConfig, execute

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden" / "replay_I_random.mcap"
CONFIG = dict(controller="I", profile="random", duration=2.0, plant="quarter", clock="lockstep",
              rate=100.0, seed=7)
FAULTS = GOLDEN.with_name("replay_faults.mcap")
FAULTS_CONFIG = dict(controller="II", profile="random", duration=1.0, plant="quarter", clock="lockstep",
                     rate=100.0, seed=5, inject=("corrupt:23", "dropout:40:3"))


def main() -> int:
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    ok = True
    for path, config in ((GOLDEN, CONFIG), (FAULTS, FAULTS_CONFIG)):
        s = execute(RunConfig(log=str(path), **config))  # type: ignore[arg-type]
        print(f"wrote {path} ({path.stat().st_size} bytes): {s['exit_reason']}, "
              f"{s['frames']['received']['total']} frames received, {s['frames']['sent']['total']} sent, "
              f"{s['missed_periods']} missed periods, {s['frames']['incomplete_samples']} incomplete samples")
        ok = ok and s["exit_reason"] == "completed"
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
