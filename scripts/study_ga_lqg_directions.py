"""Which way does the GA + LQG study (section 4.3) push ks and kt, and why?

The chapter reports ks raised (14000 -> 15200) and kt lowered (120000 -> 100670). Ours lowers
both at the default cs = 1000 N s/m and rho 1e-7; below cs ~ 230 N s/m with rho <= 1e-7
ks rises (section 5).
This script prints the evidence (README "Design studies"):

1. Physics of the quarter car under white road velocity (intensity W):
   - passive travel variance is W (m1 + m2) / (2 cs), the same for every ks and kt, so a
     stiffer spring does not reduce travel (the chapter's stated reason for raising ks);
   - the active LQG realises about the same spring, ks + Kc[x2-x1], whatever ks is, so J
     hardly depends on ks.
2. The optimum over a (ks, kt) grid, m1 = 34 kg, for four readings of eq. 4.21 / 4.3:
   A  ideal-force LQG, J_i normalised by the passive initial car (what `rig design ga-lqg` uses);
   B  the same LQG realised semi-actively (force only when it dissipates, |U| <= 493 N),
      simulated with common random numbers;
   C  J_i normalised by the passive car of the same individual;
   D  J_i = the raw variances in SI units (the chapter's words "total variance").
3. The ks optimum of A for other weights and LQG control weights.
4. The chapter's own Table 4.2 structures (before, after) with one LQG design method: the
   improvement of Table 4.3 they give, against the chapter's.
5. What sets ks's direction: J over each parameter's range (`ga_lqg.sensitivity`) for a
   perfect sensor with free control and for the default LQG, over the unprinted cs. With a
   perfect sensor ks does not matter at all; at rho 1e-7 cs decides its sign (up below ~230 N s/m);
   with costlier control (rho 1e-5) the softer spring wins at every cs.

    .venv/bin/python scripts/study_ga_lqg_directions.py        (~1 min)
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from controllers.design import ga_lqg

KS = np.linspace(8000.0, 18000.0, 6)
KT = np.linspace(80000.0, 180000.0, 5)


def j_of(rms, ref, weights=(0.65, 0.25, 0.1)) -> float:
    Ji = np.array([rms[k] for k in ga_lqg.OUTPUTS]) / np.asarray(ref, float)
    w = np.asarray(weights, float)
    return float(np.sqrt(np.sum(w * Ji**2) / np.sum(w)))


def physics(setup: ga_lqg.GALQGSetup) -> None:
    W = setup.road_intensity()
    print("1. Passive travel (white road velocity) and the LQG's effective spring, m1 = 34 kg, kt = 120000")
    print(f"{'ks N/m':>8} {'travel passive':>15} {'W(m1+m2)/(2cs)':>15} {'accel passive':>14} "
          f"{'ks+Kc[x2-x1]':>13} {'J active LQG':>13}")
    for ks in KS:
        s = replace(setup.base, ks=float(ks))
        p = ga_lqg.rms_passive(s, W)
        formula = np.sqrt(W * (s.m1 + s.m2) / (2 * s.cs))
        keff = ga_lqg.effective_stiffness(s, setup)
        J = ga_lqg.index_j(ga_lqg.rms_lqg(s, setup), setup)
        print(f"{ks:>8.0f} {p[2]:>15.5f} {formula:>15.5f} {p[0]:>14.4f} {keff:>13.0f} {J:>13.5f}")
    print()


def formulations(setup: ga_lqg.GALQGSetup) -> None:
    W = setup.road_intensity()
    grid = [(float(ks), float(kt)) for ks in KS for kt in KT]
    structs = [replace(setup.base, ks=ks, kt=kt) for ks, kt in grid]
    active = [ga_lqg.rms_lqg(s, setup) for s in structs]
    semi = ga_lqg.simulate_lqg(structs, setup, semi_active=True, duration=100.0, seed=1)
    own = [ga_lqg.rms_passive(s, W) for s in structs]
    readings = {
        "A ideal force, J / passive initial car": [j_of(r, setup.reference) for r in active],
        "B semi-active realisation, same J": [j_of(r, setup.reference) for r in semi],
        "C ideal force, J / own passive car": [j_of(r, p) for r, p in zip(active, own)],
        "D ideal force, raw variances (SI)": [float(np.sqrt(np.sum(np.array([0.65, 0.25, 0.1]) * np.array(
            [r[k] ** 2 for k in ga_lqg.OUTPUTS]) ** 2))) for r in active],
    }
    print("2. Grid optimum over ks x kt (6 x 5), m1 = 34 kg")
    print(f"{'reading':<40} {'ks best':>8} {'kt best':>8} {'J(14000,kt*)':>13} {'J(best)':>10} "
          f"{'f range':>9} {'accel at best':>14} {'accel at 14000':>15} {'J_A at best':>12}")
    for name, Js in readings.items():
        Js = np.asarray(Js)
        ib = int(np.argmin(Js))
        ks_b, kt_b = grid[ib]
        i14 = grid.index((14000.0, kt_b))
        rms = semi if name.startswith("B") else active
        f = 1.0 / Js
        ja = j_of(active[ib], setup.reference)
        print(f"{name:<40} {ks_b:>8.0f} {kt_b:>8.0f} {Js[i14]:>13.5g} {Js[ib]:>10.5g} {f.max() - f.min():>9.3g} "
              f"{rms[ib]['body_accel']:>14.4f} {rms[i14]['body_accel']:>15.4f} {ja:>12.5f}")
    print("   J(14000,kt*): J of the same reading at ks = 14000 and the best kt; J_A at best: reading A's J")
    print("   (ideal force, passive-initial normalisation) at that reading's optimum.")
    print("   f range = f_max - f_min over the grid: the GA stops at generation 0 when it is < 0.05 (step 7).")
    print()


def weights_sweep() -> None:
    print("3. Reading A: ks optimum (grid above, kt at its optimum) for other weights / LQG control weights")
    print(f"{'weights (acc, tyre, travel)':<28} {'rho 1/N^2':>10} {'ks+Kc at 14000':>15} {'ks best':>8} {'kt best':>8}")
    for weights in ((0.65, 0.25, 0.1), (0.4, 0.2, 0.4), (0.2, 0.2, 0.6), (0.1, 0.1, 0.8)):
        for rho in (1e-7, 1e-5):
            setup = ga_lqg.GALQGSetup(weights=weights, rho=rho).with_reference()
            best = min((ga_lqg.index_j(ga_lqg.rms_lqg(replace(setup.base, ks=float(ks), kt=float(kt)), setup),
                                       setup), float(ks), float(kt)) for ks in KS for kt in KT)
            keff = ga_lqg.effective_stiffness(setup.base, setup)
            print(f"{weights!s:<28} {rho:>10.0e} {keff:>15.0f} {best[1]:>8.0f} {best[2]:>8.0f}")


def chapter_structures(setup: ga_lqg.GALQGSetup) -> dict[str, tuple[float, float, float]]:
    """Change (after / before - 1) of body acceleration, tyre load and travel RMS at 20 m/s
    from the chapter's Table 4.2 structures with one LQG design method: ideal force
    (`rms_lqg`), semi-active (`simulate_lqg`, 100 s), and the chapter's Table 4.3."""
    before = ga_lqg.Structure()
    after = ga_lqg.Structure(ks=15200.0, kt=100670.0, m1=32.0)
    keys = ("body_accel", "tyre_load", "travel")

    def change(a, b) -> tuple[float, float, float]:
        return tuple(float(y / x - 1.0) for x, y in zip(a, b))

    ideal = [ga_lqg.rms_lqg(s, setup) for s in (before, after)]
    semi = ga_lqg.simulate_lqg([before, after], setup, semi_active=True, duration=100.0)
    return {"ideal force": change(*([r[k] for k in keys] for r in ideal)),
            "semi-active": change(*([r[k] for k in keys] for r in semi)),
            "chapter's Table 4.3": change(*(_accel_tyre_travel(ga_lqg.CHAPTER_TABLE_4_3[20.0][m]) for m in ("method2", "method1")))}


def _accel_tyre_travel(row: tuple[float, float, float]) -> tuple[float, float, float]:
    """A row of the chapter's Table 4.3 (tyre load, body acceleration, travel) in this script's
    order (body acceleration, tyre load, travel)."""
    tyre, accel, travel = row
    return accel, tyre, travel


def chapter_structure_table(setup: ga_lqg.GALQGSetup) -> None:
    print("4. The chapter's structures (14000, 120000, 34) -> (15200, 100670, 32), one LQG design method, 20 m/s")
    print(f"{'':<16} {'body accel':>11} {'tyre load':>10} {'travel':>8}")
    for name, ch in chapter_structures(setup).items():
        print(f"{name:<16} " + " ".join(f"{100 * c:>+{w}.0f}%" for c, w in zip(ch, (10, 9, 7))))
    print()


CS = (100.0, 150.0, 200.0, 250.0, 300.0, 500.0, 1000.0, 1317.0)
LQG_CASES = {"perfect sensor, free control": (1e-8, 1e-9), "default LQG": (1e-4, 1e-7),
             "costlier control, rho 1e-5": (1e-4, 1e-5)}


def ks_direction_by_cs() -> dict[str, dict[float, dict[str, float]]]:
    """J change (upper / lower bound - 1) of ks, kt, m1 over their GA ranges, at kt 80000 and
    m1 30 (where the GA ends), per LQG case (accel_noise, rho) and passive damping cs."""
    out: dict[str, dict[float, dict[str, float]]] = {}
    for name, (noise, rho) in LQG_CASES.items():
        out[name] = {}
        for cs in CS:
            setup = ga_lqg.GALQGSetup(base=ga_lqg.Structure(cs=cs), accel_noise=noise, rho=rho).with_reference()
            at = replace(setup.base, kt=80000.0, m1=30.0)
            out[name][cs] = {k: v["change"] for k, v in ga_lqg.sensitivity(at, setup).items()}
    return out


def _direction(change: float) -> str:
    """Sign of J(upper) / J(lower) - 1 as the direction the GA is pushed; below 1e-4 none."""
    return "none" if abs(change) < 1e-4 else "up" if change < 0 else "down"


def ks_direction_table() -> None:
    print("5. J change over each GA range (upper vs lower bound; kt 80000, m1 30), by passive damping cs")
    print(f"{'LQG':<30} {'cs N s/m':>8} {'ks':>9} {'kt':>8} {'m1':>7}  ks direction")
    for name, rows in ks_direction_by_cs().items():
        for cs, ch in rows.items():
            print(f"{name:<30} {cs:>8.0f} {100 * ch['ks']:>+8.3f}% {100 * ch['kt']:>+7.1f}% {100 * ch['m1']:>+6.1f}%  "
                  f"{_direction(ch['ks'])}")
    print("   perfect sensor: accel_noise 1e-8 (m/s^2)^2 s, rho 1e-9; default: 1e-4, 1e-7 (`rig design ga-lqg`);")
    print("   costlier control: 1e-4, 1e-5 (LQG force RMS ~80 N against ~180-200 N).")
    print("   `rig design ga-lqg --cs 100 --seed 0` ends at ks 17355, kt 80000, m1 30 (the chapter's directions).")
    print()


def main() -> None:
    setup = ga_lqg.GALQGSetup().with_reference()
    physics(setup)
    formulations(setup)
    weights_sweep()
    chapter_structure_table(setup)
    ks_direction_table()


if __name__ == "__main__":
    main()
