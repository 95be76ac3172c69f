"""scripts/fuzz_frames.py, short: 10^4 fuzzed frames of every category into a running plant
and loop (and an in-process receiver for the stale ones) are each counted by reason exactly
as the fuzzer predicts from what it sent (issue 13: the long run is 10^6)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "fuzz_frames.py"
CATEGORIES = {"valid", "bad_crc", "wrong_length", "unknown_id", "remote_frame", "error_frame", "extended_id",
              "bad_enum", "counter_skip", "counter_repeat", "replay"}


def test_ten_thousand_fuzzed_frames_are_each_counted_by_reason():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--frames", "10000", "--seed", "7", "--json"],
                          capture_output=True, text=True, timeout=600)
    out = json.loads(proc.stdout)
    bus, codec = out["bus"], out["codec"]
    assert set(bus["sent"]) == CATEGORIES and sum(bus["sent"].values()) == 10000
    assert set(codec["sent"]) == CATEGORIES | {"stale"} and sum(codec["sent"].values()) == 10000
    for phase in (bus, codec):
        for who, want in phase["expected"].items():
            got = phase["counted"][who]
            for reason, n in want.items():
                assert got.get(reason, 0) == n, (who, reason, n, got)
            drops = {k for k, v in got.items() if v and k not in ("accepted", "ignored", "second_sender")}
            assert drops <= set(want), (who, drops, want)
    loop, plant = bus["expected"]["loop"], bus["expected"]["plant"]
    for reason in ("bad_crc", "wrong_length", "unknown_id", "remote_frame", "error_frame", "extended_id",
                   "bad_enum", "counter_skip", "counter_repeat"):
        assert loop.get(reason, 0) > 0 and plant.get(reason, 0) > 0, reason
    assert codec["expected"]["codec"]["stale"] == codec["sent"]["stale"]
    assert bus["loop_overrun"] == 0 and bus["plant_overrun"] == 0 and out["ok"] and proc.returncode == 0
    # the fuzzed frames left the real streams alone: a real frame lost is one the plant
    # could not send (a send error under the flood), never one the fuzz displaced
    assert sum(bus["real_stream_counter_faults"].values()) <= bus["plant_tx_errors"]
    # the flood of interleaved counters on one message is what a second sender looks like
    assert bus["integrity_faults"].get("BENCH_FORCE", 0) > 0
