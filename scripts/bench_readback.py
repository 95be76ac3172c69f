"""Reading a run log back: the stock reader against the fast one (issue 13: `rig report` of an
hour's log in <= 120 s, i.e. 2 s per minute of run; log <= 0.35 MB per second of run).

    .venv/bin/python scripts/bench_readback.py LOG.mcap [--reads 3] [--json]

For one log, the seconds per minute of run (median of ``--reads`` reads) of:

- ``read_log`` (every record decoded: frames, records, order; what replay and the tests read):
  old = rig.logs.mcaplog.read_log_stock (the mcap library's NonSeekingReader, json per
  message: what `rig report` used), new = rig.logs.mcaplog.read_log (rig.logs.scan);
- ``report`` (`rig report --no-plots`: the run's metrics): old = the stock reader of every
  record and the figures computed from it, new = rig.logs.report.build_report (the
  sample, command and force topics as numpy columns, raw frames counted, not decoded).

It also prints the log's size per second of run [MB/s] (the run's length: the span of its
``/rig/sample`` log times plus one period; simulated time for a lockstep log), and checks that
both paths saw the same thing: messages per topic (the new path's counts against the stock
reader's records), raw frames, RUN samples and metrics; ``consistent`` is False (exit 3) if
any differs. Make a log with ``rig run --duration 60 --log /tmp/x.mcap`` (lockstep) or
``scripts/soak.py --duration 30 --log /tmp/rt.mcap`` (real time).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


T = TypeVar("T")


def _timed(fn: Callable[[], T], reads: int) -> tuple[float, T]:
    """Median wall time of ``reads`` calls [s] and the last call's result (the others' freed)."""
    times = []
    for _ in range(reads - 1):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    out = fn()
    times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _old_report(path: str) -> dict:
    """The report's figures from the stock reader's records (what `rig report` read before)."""
    from rig.logs.mcaplog import read_log_stock
    from rig.logs.metrics import active_corners, corner_metrics
    from rig.logs.report import history_from_log

    data = read_log_stock(path)
    rate = float(data.config.get("rate_hz", 500.0))
    h = history_from_log(data)
    corners = active_corners(h)
    name = str(data.config.get("profile", {}).get("name", ""))
    return {"run_samples": len(h["t"]), "frames_logged": len(data.frames),
            "metrics": corner_metrics(h, rate, bump="bump" in name, corners=corners),
            "counts": {**{f"/rig/{k}": len(v) for k, v in data.records.items()},
                       **({data.raw_topic: len(data.frames)} if data.raw_topic else {})}}


def bench(path: str, reads: int = 3) -> dict:
    from rig.logs.mcaplog import read_log, read_log_stock
    from rig.logs.report import build_report

    size = Path(path).stat().st_size
    old_read_s, old = _timed(lambda: read_log_stock(path), reads)
    new_read_s, new = _timed(lambda: read_log(path), reads)
    same_records = (old.frames == new.frames and old.records == new.records
                    and old.order == new.order)
    samples = new.records.get("sample", [])
    rate = float(new.config.get("rate_hz", 500.0))
    run_s = (samples[-1][0] - samples[0][0] + 1.0 / rate) if samples else 0.0
    counts_new = dict(new.counts)
    del old, new
    old_report_s, old_rep = _timed(lambda: _old_report(path), reads)
    new_report_s, new_rep = _timed(lambda: build_report(path, plots=False), reads)
    per_min = 60.0 / run_s if run_s > 0 else float("nan")
    checks = {
        "records_equal": same_records,
        "counts_equal": old_rep["counts"] == counts_new,
        "frames_equal": old_rep["frames_logged"] == new_rep["frames_logged"],
        "run_samples_equal": old_rep["run_samples"] == new_rep["run_samples"],
        "metrics_equal": old_rep["metrics"] == new_rep["metrics"],
    }
    return {
        "log": str(path), "log_mb": round(size / 1e6, 3), "run_s": round(run_s, 3),
        "log_mb_per_s": round(size / 1e6 / run_s, 4) if run_s > 0 else None,
        "reads": reads,
        "read_log_s": {"old": round(old_read_s, 3), "new": round(new_read_s, 3)},
        "read_log_s_per_min": {"old": round(old_read_s * per_min, 3), "new": round(new_read_s * per_min, 3)},
        "report_s": {"old": round(old_report_s, 3), "new": round(new_report_s, 3)},
        "report_s_per_min": {"old": round(old_report_s * per_min, 3), "new": round(new_report_s * per_min, 3)},
        "speedup": {"read_log": round(old_read_s / new_read_s, 2) if new_read_s else None,
                    "report": round(old_report_s / new_report_s, 2) if new_report_s else None},
        "messages": counts_new, "frames": new_rep["frames_logged"], "run_samples": new_rep["run_samples"],
        "checks": checks, "consistent": all(checks.values()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", metavar="LOG.mcap", help="a run log (rig run --log)")
    ap.add_argument("--reads", type=int, default=3, help="reads per path, the median is shown (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    from rig.output import measure, print_result

    if not 1 <= args.reads <= 100:
        print("bench_readback: error: --reads must be 1..100", file=sys.stderr)
        return 1
    out = measure("bench_readback", lambda: bench(args.log, args.reads))
    if out is None:
        return 1
    print_result(out, args.json, format_text)
    return 0 if out["consistent"] else 3


def format_text(out: dict) -> str:
    lines = [(f"{out['log']}: {out['log_mb']} MB, {out['run_s']} s of run, {out['log_mb_per_s']} MB/s "
              f"(target <= 0.35); median of {out['reads']} reads"),
             f"{'':22}{'old [s/min]':>14}{'new [s/min]':>14}{'speedup':>10}"]
    for key, label in (("read_log", "read_log (all)"), ("report", "rig report figures")):
        per = out[f"{key}_s_per_min"]
        lines.append(f"{label:22}{per['old']:>14.3f}{per['new']:>14.3f}{out['speedup'][key]:>9.1f}x")
    lines.append("target: report <= 2 s per minute of run (120 s for an hour)")
    lines.append("consistent: " + ("yes" if out["consistent"] else
                                   f"NO {[k for k, v in out['checks'].items() if not v]}"))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
