"""MCAP run log: round trip, raw frame channel named after the bus, units in the schemas,
bytes as base64, zstd chunks, kill -9 survival and `rig log repair`, old logs still read."""
from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rig.logs.mcaplog import McapLog, raw_topic, read_log

GOLDEN = Path(__file__).parent / "golden" / "replay_I_random.mcap"  # written before base64/zstd


def test_raw_topic_names_the_bus():
    assert raw_topic("rigvbus:rig0") == "/can/rigvbus/rig0"
    assert raw_topic("socketcan:can0") == "/can/socketcan/can0"


@pytest.mark.parametrize("process", [False, True], ids=["inline", "writer-process"])
def test_round_trip_keeps_write_order_and_fields(tmp_path, process):
    path = tmp_path / "run.mcap"
    log = McapLog(path, "rigvbus:t1", {"controller": "I", "rate_hz": 500}, start_time=1.0,
                  process=process)
    for i in range(300):
        log.frame(1.0 + i * 0.002, 0x200 + (i % 5), bytes([i % 256, 1, 2]), "rx", timestamp=5.0 + i)
        log.write("command", 1.0 + i * 0.002, {"sample": i, "current_FL": 0.5, "mode": "RUN"})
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
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        topics = {c.topic: c for c in summary.channels.values()}
        raw = topics["/can/rigvbus/t1"]
        schema = summary.schemas[raw.schema_id]
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data)["properties"]["data"]["contentEncoding"] == "base64"
        assert summary.statistics.channel_message_counts[raw.id] == 300
        cmd = json.loads(summary.schemas[topics["/rig/command"].schema_id].data)["properties"]
        assert cmd["current_FL"]["unit"] == "A" and cmd["current_FL"]["description"].endswith("[A]")
        msgs = list(reader.iter_messages(topics=["/can/rigvbus/t1"]))
    rec = json.loads(msgs[7][2].data)
    assert set(rec) >= {"arbitration_id", "data", "timestamp", "dlc"}
    assert base64.b64decode(rec["data"]) == bytes([7, 1, 2]) and rec["dlc"] == 3


def test_lockstep_sim_time_is_log_time_and_wall_time_a_field(tmp_path):
    path = tmp_path / "sim.mcap"
    log = McapLog(path, "rigvbus:s", {"controller": "I"}, start_time=100.0)
    log.sim_time = 100.0
    for i in range(50):
        log.sim_time = 100.0 + i * 0.002
        log.write("sample", 100.0 + i * 0.0003, {"sample": i, "BODY_ACCEL_FL": 0.1})
        log.frame(100.0 + i * 0.0003, 0x200, bytes(8), "rx", timestamp=100.0 + i * 0.0003)
    log.close()
    data = read_log(path)
    s = data.topic("sample")
    assert [t for t, _ in s] == pytest.approx([100.0 + i * 0.002 for i in range(50)])
    assert [r["wall_time"] for _, r in s] == pytest.approx([100.0 + i * 0.0003 for i in range(50)])
    with open(path, "rb") as f:
        pubs = [m.publish_time for _s, _c, m in make_reader(f).iter_messages(topics=["/rig/sample"])]
    assert pubs[-1] == pytest.approx((100.0 + 49 * 0.0003) * 1e9, abs=1e3)
    units = json.loads(make_reader(open(path, "rb")).get_summary().schemas[
        next(c.schema_id for c in make_reader(open(path, "rb")).get_summary().channels.values()
             if c.topic == "/rig/sample")].data)["properties"]
    assert units["BODY_ACCEL_FL"]["unit"] == "m/s^2" and units["wall_time"]["unit"] == "s"


def _killed_writer_log(path: Path) -> None:
    """A log whose writing process was killed with SIGKILL mid-run (no footer, torn chunk)."""
    code = textwrap.dedent(f"""
        import sys, time
        from rig.logs.mcaplog import McapLog
        log = McapLog({str(path)!r}, "rigvbus:k", {{"controller": "passive"}})
        i = 0
        while True:
            log.frame(i * 0.002, 0x200, bytes([i % 256] * 8), "rx")
            i += 1
            if i == 2000:
                print("written", flush=True)
            if i > 2000:
                time.sleep(0.0005)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
        time.sleep(0.8)  # > the 0.25 s wall-clock flush: the first 2000 frames are on disk
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()


def test_log_survives_kill_9_and_repairs_for_the_stock_reader(tmp_path):
    path = tmp_path / "killed.mcap"
    _killed_writer_log(path)
    data = read_log(path)
    assert not data.complete
    assert data.config["controller"] == "passive"
    assert len(data.frames) >= 2000  # every chunk the wall-clock flush closed is there
    assert [f.t for f in data.frames] == sorted(f.t for f in data.frames)
    # `rig log repair` (the CLI, as a user runs it) -> the stock reader with its defaults
    out = tmp_path / "fixed.mcap"
    done = subprocess.run([sys.executable, "-m", "rig.cli", "log", "repair", str(path), "--out",
                           str(out), "--json"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["messages"] == len(data.frames) + 1  # + the config record
    with open(out, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    frames = [m for _s, c, m in msgs if c.topic == "/can/rigvbus/k"]
    assert len(frames) == len(data.frames)
    assert [base64.b64decode(json.loads(m.data)["data"]) for m in frames] == [f.data for f in data.frames]
    assert read_log(out).complete


def test_repair_refuses_what_is_not_a_log(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    done = subprocess.run([sys.executable, "-m", "rig.cli", "log", "repair", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and done.stderr.count("\n") == 1
    assert "not an MCAP log" in done.stderr


def test_logs_before_base64_and_zstd_still_read():
    """The golden log (hex frame data, uncompressed chunks) reads, and `rig report` takes it."""
    data = read_log(GOLDEN)
    assert data.complete and len(data.frames) > 1000
    with open(GOLDEN, "rb") as f:
        first = next(m for _s, c, m in make_reader(f).iter_messages() if c.topic.startswith("/can/"))
    assert bytes.fromhex(json.loads(first.data)["data"]) == data.frames[0].data
    done = subprocess.run([sys.executable, "-m", "rig.cli", "report", str(GOLDEN), "--no-plots",
                           "--json"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["frames_logged"] == len(data.frames)
