"""Reading logs back fast (rig.logs.scan; issue 13: `rig report` of an hour's log): the fast
reader returns exactly what the mcap library's reader does (every record, the write order,
logs cut anywhere), counts every topic it does not decode, and `rig report`'s figures from
numpy columns equal those from every record. No timing here: scripts/bench_readback.py."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig import CORNERS
from rig.logs.mcaplog import McapLog, read_log, read_log_stock
from rig.logs.report import history_from_log, log_saturation, report_keys
from rig.logs.scan import Scan, count_frames, read_columns

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "replay_I_random.mcap"  # hex data, uncompressed chunks


def _write_log(path: Path, n: int = 3000, process: bool = False, summary: bool = True) -> None:
    """A log of many chunks: frames, samples, commands (two kinds), forces, statuses with
    keys that change, a record with NaN (JSON that orjson refuses), events."""
    log = McapLog(path, "rigvbus:rb", {"controller": "I", "rate_hz": 500.0, "plant": "quarter",
                                       "profile": {"name": "random"}, "config": {}},
                  start_time=10.0, chunk_size=16 * 1024, process=process)
    log.write("event", 10.0, {"kind": "start", "clock": "realtime", "rate_hz": 500.0})
    for k in range(n):
        t = 10.0 + k / 500.0
        for i in range(5):
            log.frame(t, 0x200 + i, bytes([(k + i) % 256] * 8), "rx", timestamp=t + 1e-4)
        s = {"sample": k, "counter": k % 16, "missing": [] if k % 7 else ["DAQ_POST"]}
        for c in CORNERS:
            s.update({f"POST_DISP_{c}": 1e-3 * math.sin(k / 20) if c == "FL" else 0.0,
                      f"BODY_ACCEL_{c}": math.cos(k / 9) if c == "FL" else 0.0,
                      f"DEFLECTION_{c}": 1e-4 * k % 3, f"TYRE_LOAD_{c}": 100.0 * math.sin(k / 5),
                      f"WHEEL_ACCEL_{c}": 0.5})
        log.write("sample", t, s)
        if k % 97 == 13:
            log.write("command", t, {"kind": "missed", "mode": "RUN", "sample": k})
        else:
            log.write("command", t, {"kind": "sample", "mode": "RUN", "sample": k, "step": k - 10,
                                     **{f"current_{c}": 0.1 * (k % 5) for c in CORNERS},
                                     **{f"drive_{c}": 1e-3 * math.sin(k / 20) for c in CORNERS},
                                     "latency_s": float("nan") if k == 50 else 1e-4})
        for i in range(3):
            log.frame(t + 1e-4, 0x100 + i, bytes([k % 256, i]), "tx")
        if k % 3 == 0:
            log.write("force", t, {"sample": k, **{c: 10.0 * k + i for i, c in enumerate(CORNERS)}})
        if k % 10 == 0:
            extra = {"STATE": 2} if k % 20 else {}
            log.write("status", t, {"frame": "DRV_STATUS", "COIL_CURRENT_FL": 0.1, **extra})
    log.write("event", 10.0 + n / 500.0, {"kind": "stop", "why": "test"})
    log.close(summary={"exit_reason": "completed", "samples": n} if summary else None,
              t=10.0 + n / 500.0)


def _stock_counts(path: Path) -> dict[str, int]:
    """Messages per topic as the mcap library's seeking reader counts them."""
    with open(path, "rb") as f:
        counts: dict[str, int] = {}
        for _s, channel, _m in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def _same(a, b) -> None:
    assert a.frames == b.frames
    assert a.order == b.order
    assert json.dumps(a.records, sort_keys=True) == json.dumps(b.records, sort_keys=True)  # NaN == NaN
    assert a.raw_topic == b.raw_topic and a.complete == b.complete


@pytest.mark.parametrize("process", [False, True], ids=["inline", "writer-process"])
def test_every_record_written_is_read_back(tmp_path, process):
    path = tmp_path / "rb.mcap"
    _write_log(path, process=process)
    data = read_log(path)
    _same(read_log_stock(path), data)
    stock = _stock_counts(path)
    assert data.counts == stock
    assert stock["/can/rigvbus/rb"] == 8 * 3000 == len(data.frames) == data.frame_count
    assert stock["/rig/sample"] == 3000 and stock["/rig/force"] == 1000
    assert math.isnan(data.topic("command")[50][1]["latency_s"])
    scan = Scan(path)
    assert sum(len(b) for batches in scan.chunks() for b in batches) == sum(stock.values())
    assert scan.indexed_chunks > 20 and scan.walked_chunks == 0  # every chunk through its index


def test_frames_counted_by_direction_in_a_stream(tmp_path):
    path = tmp_path / "rb.mcap"
    _write_log(path, n=700)
    frames = read_log_stock(path).frames
    assert count_frames(path) == {"rx": 5 * 700, "tx": 3 * 700}
    assert count_frames(path)["rx"] == sum(1 for f in frames if f.direction == "rx")


def test_topics_not_asked_for_are_counted_not_lost(tmp_path):
    path = tmp_path / "rb.mcap"
    _write_log(path, n=800)
    some = read_log(path, topics=("sample",), frames=False, order=False)
    assert set(some.records) == {"run", "sample"} and not some.frames and not some.order
    assert some.counts == _stock_counts(path)
    assert some.frame_count == 8 * 800
    assert some.records["sample"] == read_log(path).records["sample"]


def test_logs_cut_anywhere_read_as_the_stock_reader_reads_them(tmp_path):
    """A log cut at any byte (kill -9 of the writer, a disk filling): the same records as
    the mcap library's reader up to the cut, chunks without their indexes walked."""
    path = tmp_path / "rb.mcap"
    _write_log(path, n=1500, summary=False)
    raw = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    walked = 0
    rng = np.random.default_rng(3)
    for cut in [9, 100, *sorted(rng.integers(200, len(raw) - 100, 12).tolist()), len(raw) - 30]:
        cut_path.write_bytes(raw[:cut])
        fast = read_log(cut_path)
        assert not fast.complete
        _same(read_log_stock(cut_path), fast)
        scan = Scan(cut_path)
        list(scan.chunks())
        walked += scan.walked_chunks
    assert walked > 0  # some cuts fell between a chunk and its message indexes


def test_golden_log_of_the_format_before(tmp_path):
    _same(read_log_stock(GOLDEN), read_log(GOLDEN))
    assert read_log(GOLDEN).counts == _stock_counts(GOLDEN)


def test_report_figures_from_columns_equal_those_from_every_record(tmp_path):
    path = tmp_path / "rb.mcap"
    _write_log(path)
    cols = read_columns(path, ("sample", "command", "force"), keys=report_keys())
    everything = read_log_stock(path)
    h_cols, h_recs = history_from_log(cols), history_from_log(everything)
    assert set(h_cols) == set(h_recs)
    for key in h_recs:
        assert np.array_equal(h_cols[key], h_recs[key]), key
    # what the old list-building code gave, written out: commands of kind sample, step >= 0
    samples = {r["sample"]: r for _, r in everything.topic("sample")}
    forces = {r["sample"]: r for _, r in everything.topic("force")}
    cmds = [r for _, r in everything.topic("command") if r.get("kind") == "sample" and r.get("step", -1) >= 0]
    assert len(h_cols["t"]) == len(cmds) > 0
    assert h_cols["body_accel_FL"].tolist() == [samples[c["sample"]]["BODY_ACCEL_FL"] for c in cmds]
    assert h_cols["force_FL"].tolist() == [forces.get(c["sample"], {}).get("FL", 0.0) for c in cmds]
    assert h_cols["current_RR"].tolist() == [c["current_RR"] for c in cmds]
    assert cols.frame_count == 8 * 3000 and cols.config["controller"] == "I"
    assert cols.summary == {"kind": "summary", "exit_reason": "completed", "samples": 3000}
    assert log_saturation(cols) == log_saturation(everything)


def test_columns_keep_every_key_and_mark_the_missing(tmp_path):
    path = tmp_path / "rb.mcap"
    _write_log(path, n=400)
    cols = read_columns(path, ("status", "command"))
    st = cols.columns["status"]
    assert st["t"].size == 40 == cols.counts["/rig/status"]
    assert np.isnan(st["STATE"][0]) and st["STATE"][1] == 2.0  # a key some records lack
    assert list(st["frame"]) == ["DRV_STATUS"] * 40
    cmd = cols.columns["command"]
    assert (cmd["kind"] == "missed").sum() == sum(1 for k in range(400) if k % 97 == 13)


def test_bench_readback_figures_are_consistent(tmp_path):
    path = tmp_path / "rb.mcap"
    _write_log(path, n=1000)
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_readback.py"), str(path),
                           "--reads", "1", "--json"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["consistent"] and all(out["checks"].values())
    assert out["frames"] == 8000 and out["messages"] == _stock_counts(path)
    assert out["run_samples"] == 1000 - 10 - sum(1 for k in range(1000) if k % 97 == 13)
    assert out["run_s"] == pytest.approx(1000 / 500.0)
    assert out["log_mb_per_s"] == pytest.approx(path.stat().st_size / 1e6 / 2.0, rel=1e-3)
    for key in ("read_log_s_per_min", "report_s_per_min"):
        assert set(out[key]) == {"old", "new"} and all(v > 0 for v in out[key].values())


def test_bench_readback_refuses_what_is_not_a_log(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a log")
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_readback.py"), str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and done.stderr.count("\n") == 1 and "not an MCAP log" in done.stderr


def test_history_read_back_is_the_loop_s_own(tmp_path):
    """A lockstep run's RUN history, read back from its log through the columns, is the one
    the loop kept as it ran (rig.logs.history.RunHistory), series by series."""
    from rig.loop.run import RunConfig, execute

    log = tmp_path / "run.mcap"
    kept: dict = {}
    s = execute(RunConfig(controller="I", profile="random", duration=2.0, log=str(log)), history_out=kept)
    assert s["exit_reason"] == "completed"
    back = history_from_log(read_columns(log, ("sample", "command", "force"), keys=report_keys()))
    assert set(back) == set(kept) and len(back["t"]) == len(kept["t"]) == s["run_samples"] > 500
    for key in kept:
        assert np.allclose(back[key], kept[key], rtol=0, atol=1e-12), key
    frames = s["frames"]
    assert read_columns(log, ()).frame_count == (frames["sent"]["total"] + frames["received"]["total"]
                                                 + frames["discarded_at_start"])


def test_report_progress_goes_through_the_file(tmp_path):
    from rig.logs.report import build_report

    path = tmp_path / "rb.mcap"
    _write_log(path, n=2000)
    seen: list[int] = []
    rep = build_report(path, plots=False, progress=seen.append)
    assert rep["run_samples"] > 0 and len(seen) > 10
    assert seen == sorted(seen) and 0.9 * path.stat().st_size < seen[-1] <= path.stat().st_size
