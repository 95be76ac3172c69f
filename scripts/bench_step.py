#!/usr/bin/env python
"""Per-sample cost of the control step: estimator step + control law + Bingham inverse.

For every law in controllers.laws (or the ones given with --law) this times, sample by
sample on one corner, in one run:
  - estimator: SteadyStateEstimator.step (precomputed steady-state gain, plain floats);
  - law: ControlLaw.update (wanted force + semi-active clip);
  - inverse: ControlLaw.current (Bingham inverse, eq. 4.32);
  - step: the three together (one perf_counter_ns pair around all of them);
and, in the same run, filterpy's generic KalmanFilter predict + update on the same 5-state,
3-measurement corner model (raw kf.predict(u); kf.update(z)), and the CornerKalman wrapper.

Prints p50 and p99 in microseconds (timer overhead, measured and printed, is not subtracted).
Targets (issue 4): step p50 <= 15 us; estimator >= 3x faster than the generic filter step.
Full car (issue 15): controller I's step on the full car (7-DOF estimator + coupled predictor
+ four laws + four inverses, rig.loop.control.FullCarController.step_all) p50 <= 60 us.
The measurement stream is a synthetic random-road-like signal (deterministic seed), so the
sign branches of the laws and the inverse are exercised.

    .venv/bin/python scripts/bench_step.py                 # all laws, 20000 samples
    .venv/bin/python scripts/bench_step.py --law controller_i --samples 50000 --json
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import random
import sys
import time

import numpy as np

from controllers.estimator import CornerKalman, SteadyStateEstimator
from controllers.models import quarter_car
from controllers.params import DAMPER_PRESETS, DEFAULT_DAMPER

try:  # the control laws (built in parallel); fall back to an inline skyhook if absent
    from controllers.laws import LAWS, Measurement, make_law
except ImportError:  # pragma: no cover - only before controllers.laws lands
    LAWS, Measurement, make_law = None, None, None


class _InlineSkyhook:
    """Continuous skyhook u = c_sky x2' - cs v with the semi-active clip, for when
    controllers.laws is not importable."""

    name = "skyhook_inline"

    def __init__(self, damper) -> None:
        from controllers.bingham import BinghamInverse

        self._inv = BinghamInverse(damper)
        self._cs = damper.cs

    def update(self, measurement, estimate) -> float:
        return 3000.0 * estimate[2] - self._cs * estimate[3]

    def current(self, u: float, v: float) -> float:
        return self._inv(u, v)


def stream(n: int, seed: int = 1) -> list[tuple[float, float, float, float]]:
    """Synthetic DAQ samples (accel m/s^2, deflection m, tyre load N, x0 m) at 500 Hz."""
    rng = random.Random(seed)
    out = []
    for k in range(n):
        t = k * 0.002
        x0 = 0.01 * math.sin(2 * math.pi * 1.3 * t) + 0.002 * math.sin(2 * math.pi * 9.7 * t)
        defl = 0.008 * math.sin(2 * math.pi * 1.2 * t + 0.4) + 0.001 * rng.gauss(0, 1)
        accel = 1.5 * math.sin(2 * math.pi * 1.2 * t + 2.0) + 0.3 * rng.gauss(0, 1)
        load = 400.0 * math.sin(2 * math.pi * 9.5 * t) + 20.0 * rng.gauss(0, 1)
        out.append((accel, defl, load, x0))
    return out


def percentiles(samples_ns: list[int]) -> dict[str, float]:
    """p50 and p99 [us] of a list of durations [ns]."""
    a = np.asarray(samples_ns, dtype=float) / 1000.0
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99))}


def timer_overhead(n: int = 20000) -> float:
    """Median cost of an empty perf_counter_ns pair [us]."""
    clock = time.perf_counter_ns
    d = []
    for _ in range(n):
        t0 = clock()
        d.append(clock() - t0)
    return float(np.median(d)) / 1000.0


def bench_law(law, data, damper) -> dict[str, dict[str, float]]:
    """Time estimator, law, inverse and the whole step per sample for one law instance."""
    est = SteadyStateEstimator(quarter_car(cs=damper.cs))
    clock = time.perf_counter_ns
    t_est, t_law, t_inv, t_step = [], [], [], []
    u = 0.0
    for accel, defl, load, x0 in data:
        m = Measurement(accel, defl, x0, load) if Measurement is not None else None
        t0 = clock()
        x = est.step(accel, defl, load, x0, u)
        t1 = clock()
        u = law.update(m, x)
        t2 = clock()
        law.current(u, x[3])
        t3 = clock()
        t_est.append(t1 - t0)
        t_law.append(t2 - t1)
        t_inv.append(t3 - t2)
        t_step.append(t3 - t0)
    return {
        "estimator": percentiles(t_est),
        "law": percentiles(t_law),
        "inverse": percentiles(t_inv),
        "step": percentiles(t_step),
    }


def bench_generic(data, damper) -> dict[str, dict[str, float]]:
    """filterpy KalmanFilter predict+update (raw) and the CornerKalman wrapper, per sample."""
    wrapper = CornerKalman(quarter_car(cs=damper.cs))
    raw = CornerKalman(quarter_car(cs=damper.cs)).kf
    J = wrapper.corner.J
    clock = time.perf_counter_ns
    t_raw, t_wrap = [], []
    for accel, defl, load, x0 in data:
        uu = np.array([[0.0], [x0], [0.0], [x0]])
        z = np.array([[accel], [defl], [load - J[2, 1] * x0]])
        t0 = clock()
        raw.predict(u=uu)
        raw.update(z)
        t1 = clock()
        wrapper.step(accel, defl, load, x0, 0.0)
        t2 = clock()
        t_raw.append(t1 - t0)
        t_wrap.append(t2 - t1)
    return {"filterpy_predict_update": percentiles(t_raw), "corner_kalman_step": percentiles(t_wrap)}


def bench_fullcar(data, damper_name: str) -> dict[str, dict[str, float]]:
    """Full-car controllers I and II (rig.loop.control.FullCarController: the 7-DOF estimator, the
    coupled predictor over all four dampers' command histories, the four laws and inverses,
    the current beliefs), one step_all per sample for the four corners; and the estimator
    alone. Corners get the stream shifted by a quarter of it each, so they differ."""
    from rig.loop.control import build_controls

    n = len(data)
    out = {}
    for name in ("I", "II"):
        ctl = build_controls(name, plant="full", damper=damper_name)
        est = ctl.control.estimator
        clock = time.perf_counter_ns
        t_step, t_est = [], []
        keys = ("body_accel", "deflection", "tyre_load", "post_disp")
        for k in range(n):
            meas = [dict(zip(keys, data[(k + i * n // 4) % n])) for i in range(4)]
            # the stream is (accel, defl, load, x0): the dict keys follow it
            t0 = clock()
            ctl.step_all(meas)
            t1 = clock()
            t_step.append(t1 - t0)
        z = np.zeros(12)
        w = np.zeros(4)
        u = np.zeros(4)
        for _ in range(n):
            t0 = clock()
            est.step(z, w, u)
            t_est.append(clock() - t0)
        out[name] = {"step_4_corners": percentiles(t_step), "estimator": percentiles(t_est)}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--law", action="append", help="law name (repeatable; default: every registered law)")
    parser.add_argument("--samples", type=int, default=20000, help="samples per law (default 20000 = 40 s at 500 Hz)")
    parser.add_argument("--damper", default=DEFAULT_DAMPER, choices=sorted(DAMPER_PRESETS), help="damper preset")
    parser.add_argument("--no-gc", action="store_true", help="disable the garbage collector while timing")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args(argv)
    if args.samples < 100:
        parser.error("--samples must be >= 100")
    damper = DAMPER_PRESETS[args.damper]
    data = stream(args.samples)
    note = None
    if make_law is None:
        laws = {"skyhook_inline": _InlineSkyhook(damper)}
        note = "controllers.laws not importable: inline skyhook used"
    else:
        names = args.law or list(LAWS)
        laws = {}
        for name in names:
            try:
                laws[name] = make_law(name, damper=damper)
            except ValueError as exc:
                print(f"bench_step: error: {exc}", file=sys.stderr)
                return 1
    if args.no_gc:
        gc.disable()
    overhead = timer_overhead()
    print(f"generic filterpy filter, {args.samples} samples ...", file=sys.stderr)
    generic = bench_generic(data, damper)
    results = {}
    for name, law in laws.items():
        print(f"law {name}, {args.samples} samples ...", file=sys.stderr)
        if hasattr(law, "reset"):
            law.reset()
        results[name] = bench_law(law, data, damper)
    print(f"full-car controllers I and II (4 corners), {args.samples} samples ...", file=sys.stderr)
    fullcar = bench_fullcar(data, args.damper)
    gc.enable()
    g50 = generic["filterpy_predict_update"]["p50_us"]
    out = {
        "samples": args.samples,
        "damper": args.damper,
        "timer_overhead_us": overhead,
        "generic": generic,
        "laws": results,
        "fullcar": fullcar,
        "estimator_speedup_vs_filterpy_p50": {n: g50 / r["estimator"]["p50_us"] for n, r in results.items()},
        "targets": {
            "step_p50_le_15us": all(r["step"]["p50_us"] <= 15.0 for r in results.values()),
            "estimator_3x_faster": all(g50 / r["estimator"]["p50_us"] >= 3.0 for r in results.values()),
            "fullcar_I_step_p50_le_60us": fullcar["I"]["step_4_corners"]["p50_us"] <= 60.0,
        },
        "note": note,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"per-sample cost, one corner, {args.samples} samples, damper {args.damper} (us; timer pair {overhead:.3f} us not subtracted)")
    print(f"{'':28s}{'p50':>8s}{'p99':>8s}")
    for key, label in (("filterpy_predict_update", "filterpy predict+update"), ("corner_kalman_step", "CornerKalman.step")):
        r = generic[key]
        print(f"{label:28s}{r['p50_us']:8.2f}{r['p99_us']:8.2f}")
    for name, r in results.items():
        print(f"-- law {name}")
        for part in ("estimator", "law", "inverse", "step"):
            print(f"  {part:26s}{r[part]['p50_us']:8.2f}{r[part]['p99_us']:8.2f}")
        print(f"  estimator speedup vs filterpy (p50): {g50 / r['estimator']['p50_us']:.1f}x")
    for name, r in fullcar.items():
        print(f"-- full-car controller {name} (7-DOF estimator + coupled predictor + 4 laws + 4 inverses)")
        print(f"  {'step, 4 corners':26s}{r['step_4_corners']['p50_us']:8.2f} {r['step_4_corners']['p99_us']:8.2f}")
        print(f"  {'estimator alone (18 st.)':26s}{r['estimator']['p50_us']:8.2f} {r['estimator']['p99_us']:8.2f}")
    print(f"targets: step p50 <= 15 us: {'met' if out['targets']['step_p50_le_15us'] else 'MISSED'}; "
          f"estimator >= 3x faster: {'met' if out['targets']['estimator_3x_faster'] else 'MISSED'}; "
          f"full-car I step p50 <= 60 us: {'met' if out['targets']['fullcar_I_step_p50_le_60us'] else 'MISSED'}")
    if note:
        print(f"note: {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
