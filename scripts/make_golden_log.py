#!/usr/bin/env python
"""Record the small golden run log the replay test uses (tests/golden/replay_I_random.mcap).

A 2 s random drive, controller I, quarter plant, lockstep, 100 Hz (small file). Re-record it
when a control law or the estimator changes on purpose:

    .venv/bin/python scripts/make_golden_log.py
"""
from __future__ import annotations

import sys
from pathlib import Path

from rig.loop.run import RunConfig, execute

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden" / "replay_I_random.mcap"
CONFIG = dict(controller="I", profile="random", duration=2.0, plant="quarter", clock="lockstep",
              rate=100.0, seed=7)


def main() -> int:
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    s = execute(RunConfig(log=str(GOLDEN), **CONFIG))
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes): {s['exit_reason']}, "
          f"{s['frames']['received']['total']} frames received, {s['frames']['sent']['total']} sent")
    return 0 if s["exit_reason"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
