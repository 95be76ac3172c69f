"""Soak: one long real-time run at the default 500 Hz with the plant beside the loop.

    .venv/bin/python scripts/soak.py --duration 600 [--json] [--log FILE] [--controller I]

Runs `rig run`'s own code path (rig.loop.run.execute: a real-time `rig plant` process on a
fresh rigvbus channel, the loop, an MCAP log) without the per-sample history (a long run keeps
running figures, not a list per sample), then reads the log back. Reports:

- frames the plant reports it sent against the frames the loop saw: those queued before the
  loop started (``discarded_at_start``) plus those it received; ``lost_after_join`` is the
  difference (the loop's bus is on the channel before the plant starts, so nothing the plant
  sends goes unseen); and the raw rx frames in the log against the loop's count;
- loop latency p50/p99/max (sample's last frame read -> damper command sent), deadline misses
  (latency over the period) and missed periods (no sample within 1.5 periods), per 10^4 periods;
- RSS of this process (the loop) at its start and end, and while the loop runs (first and
  last second of the profile: ``rss_growth_mb`` is their difference, imports and the profile
  excluded), its peak before and after reading the log back;
- log size (MB and MB per second of run: of the periods the run had, ``run_s``, which is
  shorter than ``--duration`` when the run ended early), the time to read every raw frame
  back (``read_frames_s``: rig.logs.scan.count_frames, which counts the rx frames logged in
  constant memory; read_log would hold every record, ~290 MB per minute of run) and to build
  `rig report`'s figures from it (no plots).

Targets (issue 13): 0 frames lost after join; p99 <= 250 us; <= 1 deadline miss in 10^4
periods; RSS growth <= 50 MB; log <= 0.35 MB/s; `rig report` of an hour's log <= 120 s.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def soak(duration: float, controller: str = "I", log: str | None = None, progress=None,
         sensor_timeout: int = 10) -> dict:
    from rig.logs.report import build_report
    from rig.logs.scan import count_frames
    from rig.loop.run import RunConfig, execute

    tmpdir = None
    if log is None:
        tmpdir = tempfile.TemporaryDirectory(prefix="soak-")
        log = os.path.join(tmpdir.name, "soak.mcap")
    cfg = RunConfig(controller=controller, profile="random", duration=duration, clock="realtime",
                    log=log, keep_history=False, sensor_timeout=sensor_timeout)
    rss_start = rss_mb()
    marks: dict[str, float] = {}

    def on_step(step: int, n: int) -> None:  # once per second of profile: RSS while the loop runs
        if step and "loop_start" not in marks:
            marks["loop_start"] = rss_mb()
        marks["loop_end"] = rss_mb()

    t0 = time.monotonic()
    summary = execute(cfg, progress=progress, on_step=on_step)
    wall = time.monotonic() - t0
    rss_end = rss_mb()
    peak_before_read = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    size = Path(summary.get("log") or log).stat().st_size
    t1 = time.monotonic()
    rx_logged = count_frames(summary.get("log") or log).get("rx", 0)
    read_s = time.monotonic() - t1
    t2 = time.monotonic()
    try:
        build_report(summary.get("log") or log, plots=False)
        report_s = round(time.monotonic() - t2, 2)
    except Exception as exc:  # a short run may have too little for some figure
        report_s = f"failed: {exc}"
    frames = summary["frames"]
    plant_sent = (summary.get("plant_process") or {}).get("frames_sent")
    seen = frames["discarded_at_start"] + frames["received"]["total"]
    periods = max(1, summary["samples"] + summary["missed_periods"])
    rate = float(summary.get("rate_hz", 500.0))
    out = {
        "duration_s": duration, "sensor_timeout": sensor_timeout, "wall_s": round(wall, 2), "exit_reason": summary["exit_reason"],
        "message": summary["message"],
        "plant_frames_sent": plant_sent, "discarded_at_start": frames["discarded_at_start"],
        "frames_received": frames["received"]["total"], "rx_frames_logged": rx_logged,
        "lost_after_join": None if plant_sent is None else plant_sent - seen,
        "log_missing_rx": frames["received"]["total"] - rx_logged,
        "dropped": frames["dropped"],
        "samples": summary["samples"], "latency_us": summary["latency"],
        "deadline_misses": summary["deadline_misses"], "missed_periods": summary["missed_periods"],
        "deadline_misses_per_1e4": round(1e4 * summary["deadline_misses"] / periods, 3),
        "missed_periods_per_1e4": round(1e4 * summary["missed_periods"] / periods, 3),
        "rss_start_mb": round(rss_start, 1), "rss_end_mb": round(rss_end, 1),
        "rss_loop_start_mb": round(marks["loop_start"], 1) if "loop_start" in marks else None,
        "rss_loop_end_mb": round(marks["loop_end"], 1) if "loop_end" in marks else None,
        "rss_growth_mb": (round(marks["loop_end"] - marks["loop_start"], 1) if "loop_start" in marks
                          else None),
        "rss_peak_mb_before_read": round(peak_before_read, 1),
        "rss_peak_mb_with_read": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "run_s": round(periods / rate, 2),
        "log_mb": round(size / 1e6, 2), "log_mb_per_s": round(size / 1e6 / max(periods / rate, 1e-9), 3),
        "read_frames_s": round(read_s, 2), "report_s": report_s,
        "load_average": os.getloadavg(),
    }
    if tmpdir is not None:
        tmpdir.cleanup()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="run length [s] (default 60)")
    ap.add_argument("--controller", default="I", help="control law (default I)")
    ap.add_argument("--sensor-timeout", type=int, default=10, metavar="N",
                    help="missed DAQ samples in a row before SAFE (default 10, as rig run; a loaded machine "
                         "that starves the plant may need more to soak at all)")
    ap.add_argument("--log", default=None, help="keep the log here (default: a temporary file, removed)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    from rig.output import measure, print_result

    def progress(msg: str) -> None:
        print(f"soak: {msg}", file=sys.stderr, flush=True)

    out = measure("soak", lambda: soak(args.duration, args.controller, args.log, progress, args.sensor_timeout))
    if out is None:
        return 1
    print_result(out, args.json, lambda o: "\n".join(f"{k:24} {v}" for k, v in o.items()))
    return 0 if out["lost_after_join"] == 0 and out["log_missing_rx"] == 0 else 3


if __name__ == "__main__":
    sys.exit(main())
