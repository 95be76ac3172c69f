"""Which way does the GA + LQG study (seed 4.3) push ks and kt, and why?

Prints J (eq. 4.21, normalised by the passive initial car) on a grid over ks and kt, at
m1 = 34 kg, for the seed's weights and for a few others and LQG control weights. The seed
reports ks raised (14000 -> 15200) and kt lowered (120000 -> 100670). In this linear model
kt always goes down. ks goes down whenever body acceleration dominates the weights.

    .venv/bin/python scripts/study_ga_lqg_directions.py
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from controllers.design import ga_lqg


def grid_optimum(setup: ga_lqg.GALQGSetup) -> tuple[float, float, float]:
    best = (np.inf, 0.0, 0.0)
    for ks in np.linspace(8000, 18000, 11):
        for kt in np.linspace(80000, 180000, 11):
            s = replace(setup.base, ks=float(ks), kt=float(kt))
            J = ga_lqg.index_j(ga_lqg.rms_lqg(s, setup), setup)
            best = min(best, (J, float(ks), float(kt)))
    return best


def main() -> None:
    print(f"{'weights (acc, tyre, travel)':<28} {'rho 1/N^2':>10} {'J init':>8} {'J best':>8} {'ks best':>8} {'kt best':>8}")
    for weights in ((0.65, 0.25, 0.1), (0.4, 0.2, 0.4), (0.2, 0.2, 0.6), (0.1, 0.1, 0.8)):
        for rho in (1e-7, 1e-5):
            setup = ga_lqg.GALQGSetup(weights=weights, rho=rho).with_reference()
            J0 = ga_lqg.index_j(ga_lqg.rms_lqg(setup.base, setup), setup)
            J, ks, kt = grid_optimum(setup)
            print(f"{str(weights):<28} {rho:>10.0e} {J0:>8.4f} {J:>8.4f} {ks:>8.0f} {kt:>8.0f}")


if __name__ == "__main__":
    main()
