#!/usr/bin/env python
"""Bench identification over a real-time bus, the way a bench user runs it, on bench configs
the tests were not tuned on; prints every lag figure's error against the configured model.

For each config: `rig plant --model bench --clock realtime --config C --bus rigvbus:CH` as
its own process, a CPU-bound process beside it (`python -c 'while 1: pass'`, started and
ended here), then `rig identify-lag --bus rigvbus:CH --json` joined to that plant. Errors
are identified minus configured (controllers.identification.expected_step_times for t10,
t63, t90; the configured dead time and time constant of the step's direction), in ms, per
transition; the issue's bound is 0.5 ms on every figure. The excluded steps (and why) and
the plant's late samples / overruns (DAQ_TIMING) are printed beside.

    .venv/bin/python scripts/bench_identify.py [--repeats 2] [--clock realtime|lockstep] [--no-hog]
        [--configs NAME,...] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from controllers.identification import LAG_FIGURES, expected_step_times
from controllers.params import BinghamParams, LagParams

# Bench configs the tests do not use (tests/test_identify_bench.py tunes nothing on these):
# other lags, a strongly asymmetric rise/fall, and a concave Bingham curve (a1 < 0: the
# force flattens toward the top of the current range, so b > 1 in r = b g + (1 - b) g^2).
CONFIGS = {
    "slow-lag": (LagParams(0.014, 0.020, 0.018, 0.028),
                 BinghamParams(cs=600.0, a1=200.0, a2=900.0, a3=150.0, i_min=0.0, i_max=2.0)),
    "asymmetric": (LagParams(0.003, 0.006, 0.020, 0.035),
                   BinghamParams(cs=400.0, a1=300.0, a2=840.0, a3=120.0, i_min=0.0, i_max=2.0)),
    "concave": (LagParams(0.009, 0.011, 0.012, 0.019),
                BinghamParams(cs=500.0, a1=-150.0, a2=1400.0, a3=100.0, i_min=0.0, i_max=2.0)),
}


def config_text(lag: LagParams, damper: BinghamParams) -> str:
    return ("[plant]\nmodel = \"bench\"\n[lag]\n"
            f"dead_time_rise = {lag.dead_time_rise}\ntime_constant_rise = {lag.time_constant_rise}\n"
            f"dead_time_fall = {lag.dead_time_fall}\ntime_constant_fall = {lag.time_constant_fall}\n"
            "[damper]\n"
            f"cs = {damper.cs}\na1 = {damper.a1}\na2 = {damper.a2}\na3 = {damper.a3}\n"
            f"i_min = {damper.i_min}\ni_max = {damper.i_max}\n")


def expected(lag: LagParams, damper: BinghamParams, label: str) -> dict[str, float]:
    i0, i1 = (float(x) for x in label[:-1].split("-"))
    out = expected_step_times(lag, damper, i0, i1)
    rising = i1 > i0
    out["dead_time"] = lag.dead_time_rise if rising else lag.dead_time_fall
    out["time_constant"] = lag.time_constant_rise if rising else lag.time_constant_fall
    return out


def errors_ms(result: dict, lag: LagParams, damper: BinghamParams) -> dict[str, dict[str, float]]:
    """{transition: {figure: identified - configured [ms]}}."""
    out = {}
    for label, row in result["transitions"].items():
        want = expected(lag, damper, label)
        out[label] = {f: (row[f]["mean"] - want[f]) * 1e3 for f in LAG_FIGURES}
    return out


def start_plant(channel: str, config: Path, clock: str = "realtime") -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "plant", "--model", "bench", "--clock", clock,
                             "--config", str(config), "--bus", f"rigvbus:{channel}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise SystemExit(f"plant did not start: {proc.stderr.read().strip()[-300:]}")
    return proc


def stop(proc: subprocess.Popen | None) -> str:
    if proc is None or proc.poll() is not None:
        return ""
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return (err or "").strip().splitlines()[-1] if err else ""


def run_one(name: str, repeats: int, hog: bool, work: Path, clock: str = "realtime") -> dict:
    lag, damper = CONFIGS[name]
    config = work / f"{name}.toml"
    config.write_text(config_text(lag, damper))
    channel = f"bench-identify-{os.getpid()}-{name}"
    plant = start_plant(channel, config, clock)
    burner = subprocess.Popen([sys.executable, "-c", "while 1: pass"]) if hog else None
    try:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "rig.cli", "identify-lag", "--bus", f"rigvbus:{channel}",
                               "--repeats", str(repeats), "--json", "--no-plots", "--out", str(work / name)],
                              capture_output=True, text=True, timeout=1800)
        wall = time.monotonic() - t0
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
        plant_line = stop(plant)
    if proc.returncode != 0:
        return {"config": name, "error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "?"}
    result = json.loads(proc.stdout)
    errs = errors_ms(result, lag, damper)
    worst = max(abs(v) for row in errs.values() for v in row.values())
    return {"config": name, "errors_ms": errs, "worst_ms": worst, "excluded_steps": result["excluded_steps"],
            "timing": result["timing"], "wall_s": wall, "plant": plant_line,
            "n": {label: row["n"] for label, row in result["transitions"].items()}}


def print_one(r: dict) -> None:
    if "error" in r:
        print(f"\n{r['config']}: FAILED: {r['error']}")
        return
    print(f"\n{r['config']}: worst error {r['worst_ms']:.3f} ms (bound 0.5 ms), {r['wall_s']:.0f} s wall")
    print(f"{'transition':>10} {'n':>3} " + " ".join(f"{f:>13}" for f in LAG_FIGURES) + "   [ms, identified - configured]")
    for label in sorted(r["errors_ms"], key=lambda lab: (not lab.startswith("0-"), lab)):
        row = r["errors_ms"][label]
        print(f"{label:>10} {r['n'][label]:>3} " + " ".join(f"{row[f]:13.3f}" for f in LAG_FIGURES))
    ex, tm = r["excluded_steps"], r["timing"]
    print(f"excluded steps {ex['count']} {ex['reasons']} after {ex['repeat_rounds']} repeat round(s); plant late "
          f"samples {tm['late_samples']}, overruns {tm['overruns']}; answer latency "
          + (f"p50 {tm['answer_latency_ms']['p50']:.2f} / p99 {tm['answer_latency_ms']['p99']:.2f} ms"
             if tm["answer_latency_ms"] else "n/a"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=2, help="identify-lag --repeats (default 2)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {', '.join(CONFIGS)}")
    ap.add_argument("--no-hog", action="store_true", help="no CPU-bound process beside the plant")
    ap.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                    help="the plant's clock (default realtime; lockstep for the reference figures)")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args()
    names = [n for n in args.configs.split(",") if n]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        ap.error(f"unknown config {', '.join(unknown)}")
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-identify-") as tmp:
        for name in names:
            print(f"{name}: identifying over the bus ({args.clock} plant) ...", file=sys.stderr, flush=True)
            r = run_one(name, args.repeats, not args.no_hog, Path(tmp), args.clock)
            results.append(r)
            if not args.json:
                print_one(r)
    ok = all("error" not in r and r["worst_ms"] <= 0.5 for r in results)
    if args.json:
        print(json.dumps({"results": results, "all_within_0.5_ms": ok}))
    else:
        print(f"\nall figures within 0.5 ms: {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
