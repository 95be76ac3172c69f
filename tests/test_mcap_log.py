"""MCAP run log: round trip, raw frame channel named after the bus, and kill -9 survival."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

from mcap.reader import make_reader

from rig.mcaplog import McapLog, raw_topic, read_log


def test_raw_topic_names_the_bus():
    assert raw_topic("rigvbus:rig0") == "/can/rigvbus/rig0"
    assert raw_topic("socketcan:can0") == "/can/socketcan/can0"


def test_round_trip_keeps_write_order_and_fields(tmp_path):
    path = tmp_path / "run.mcap"
    log = McapLog(path, "rigvbus:t1", {"controller": "I", "rate_hz": 500}, start_time=1.0)
    for i in range(300):
        log.frame(1.0 + i * 0.002, 0x200 + (i % 5), bytes([i % 256, 1, 2]), "rx", timestamp=5.0 + i)
        log.write("command", 1.0 + i * 0.002, {"sample": i, "I_FL": 0.5})
    log.close(summary={"exit_reason": "completed"}, t=2.0)
    data = read_log(path)
    assert data.complete
    assert data.raw_topic == "/can/rigvbus/t1"
    assert len(data.frames) == 300
    assert data.frames[7].arbitration_id == 0x202 and data.frames[7].data == bytes([7, 1, 2])
    assert data.frames[7].timestamp == 12.0 and data.frames[7].direction == "rx"
    assert [r["sample"] for _, r in data.topic("command")] == list(range(300))
    assert data.config["controller"] == "I"
    assert data.summary["exit_reason"] == "completed"
    # interleaving preserved: frame i is followed by command i
    assert data.order[1:5] == [("frame", 0), ("command", 0), ("frame", 1), ("command", 1)]
    # a seeking reader (external tools) sees the raw channel with a jsonschema schema
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: c for c in summary.channels.values()}
    raw = topics["/can/rigvbus/t1"]
    assert summary.schemas[raw.schema_id].encoding == "jsonschema"
    assert summary.statistics.channel_message_counts[raw.id] == 300
    rec = json.loads(next(make_reader(open(path, "rb")).iter_messages(topics=["/can/rigvbus/t1"]))[2].data)
    assert set(rec) >= {"arbitration_id", "data", "timestamp"}


def test_log_survives_kill_9(tmp_path):
    path = tmp_path / "killed.mcap"
    code = textwrap.dedent(f"""
        import sys, time
        from rig.mcaplog import McapLog
        log = McapLog({str(path)!r}, "rigvbus:k", {{"controller": "passive"}})
        i = 0
        while True:
            log.frame(i * 0.002, 0x200, bytes(8), "rx")
            i += 1
            if i == 2000:
                print("written", flush=True)
            if i > 2000:
                time.sleep(0.0005)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    data = read_log(path)
    assert not data.complete
    assert data.config["controller"] == "passive"
    # every chunk closed by the 0.2 s (log time) flush is there: at least 1900 of the 2000 frames
    assert len(data.frames) >= 1900
    assert [f.t for f in data.frames] == sorted(f.t for f in data.frames)
