#!/usr/bin/env python
"""Wall time of the in-process quarter-car simulations (the ones that share
controllers.quarter_step): the GA-LQG batched time-domain simulation and the design
simulation.

  - lqg_batch: controllers.design.ga_lqg.simulate_lqg on a population of --population
    structures (one generation's candidates, spread over the GA's bounds), semi-active,
    --duration s at 2 ms: all candidates stepped at once on common random numbers;
  - ga_generation: the GA's own fitness for the same population, one generation evaluated in
    this process (ga_lqg.evaluate_structure: LQG design + closed-loop covariance, no time
    stepping; for comparison: the GA proper does not step the car);
  - sim_bump: controllers.sim.simulate, controller I (MR damper, 28 ms lag) over the bump of
    eq. 4.44, 3 s at 0.5 ms substeps (6000 plant steps);
  - sim_random: the same law over 10 s of the random road of 4.4.3.2 (20000 plant steps).

Each is run --repeat times; prints per case the median wall time and the median and fastest
CPU time of the process [s] (the CPU time is the figure to compare on a shared machine: other
processes stretch the wall time, not it). With --baseline FILE (the --json output of an
earlier run, e.g. of the tree before a change) the baseline's median CPU time is printed
beside it with the ratio now/baseline.

    PYTHONPATH=/path/to/old/tree .venv/bin/python scripts/bench_quarter_step.py --json > /tmp/before.json
    .venv/bin/python scripts/bench_quarter_step.py --baseline /tmp/before.json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from controllers import sim
from controllers.design import ga_lqg
from controllers.laws import make_law
from controllers.smc_design import design_smc


def _structures(n: int) -> list[ga_lqg.Structure]:
    rng = np.random.default_rng(0)
    b = ga_lqg.GALQGSetup().bounds
    return [ga_lqg.Structure(ks=float(rng.uniform(*b["ks"])), kt=float(rng.uniform(*b["kt"])),
                             m1=float(rng.uniform(*b["m1"]))) for _ in range(n)]


def cases(population: int, duration: float) -> dict[str, Callable[[], object]]:
    setup = ga_lqg.GALQGSetup().with_reference()
    structs = _structures(population)
    gains = design_smc(tau=0.028)
    bump = sim.bump_input(3.0)
    rnd = sim.random_input(10.0, seed=0)

    def law():
        return make_law("smc", actuator="mr", tau=0.028, gains=gains)

    return {
        "ga_generation": lambda: [ga_lqg.evaluate_structure((s.ks, s.kt, s.m1), setup) for s in structs],
        "lqg_batch": lambda: ga_lqg.simulate_lqg(structs, setup, semi_active=True, duration=duration, settle=1.0),
        "sim_bump": lambda: sim.simulate(law(), bump, lag=0.028),
        "sim_random": lambda: sim.simulate(law(), rnd, lag=0.028),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--population", type=int, default=100, help="structures in the LQG batch (default 100)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds simulated by the LQG batch (default 10)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per case (default 5)")
    ap.add_argument("--baseline", help="JSON of an earlier run to print beside")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.population < 1 or a.repeat < 1 or a.duration <= 1.0:
        print("error: --population and --repeat must be >= 1, --duration > 1 s", file=sys.stderr)
        return 2
    base = None
    if a.baseline:
        try:
            with open(a.baseline) as f:
                base = json.load(f)["cases"]
        except (OSError, ValueError, KeyError) as e:
            print(f"error: cannot read baseline {a.baseline}: {e}", file=sys.stderr)
            return 2
    out: dict[str, dict[str, float]] = {}
    for name, fn in cases(a.population, a.duration).items():
        fn()  # warm-up
        wall, cpu = [], []
        for _ in range(a.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        out[name] = {"wall_median_s": statistics.median(wall), "cpu_median_s": statistics.median(cpu),
                     "cpu_min_s": min(cpu)}
        print(f"{name}: done", file=sys.stderr)
    if a.json:
        print(json.dumps({"population": a.population, "duration_s": a.duration, "repeat": a.repeat,
                          "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "cases": out}))
        return 0
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}")
    print(f"{'case':<12} {'wall p50 s':>10} {'cpu p50 s':>10} {'cpu min s':>10}"
          + (f" {'base cpu p50':>13} {'ratio':>6}" if base else ""))
    for name, r in out.items():
        line = f"{name:<12} {r['wall_median_s']:>10.4f} {r['cpu_median_s']:>10.4f} {r['cpu_min_s']:>10.4f}"
        if base and name in base:
            b = base[name]["cpu_median_s"]
            line += f" {b:>13.4f} {r['cpu_median_s'] / b:>6.2f}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
