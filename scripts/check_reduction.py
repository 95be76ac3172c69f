#!/usr/bin/env python
"""Cross-check of `rig design reduce` (Tables 4.10-4.11) against python-control.

For the 20th-order full-car H-inf controller K this prints, per order: the error norms
||K - Kk||_H, ||K - Kk||_inf and the weighted loop norm gamma_k for
  - ours: balanced truncation (bt) and modal truncation (mt, the slowest |lambda| kept);
  - python-control: control.balred(K, k, method="truncate") (BT) and
    control.modred on K in its real modal (eigenvector) basis, eliminating the fastest
    modes, method "truncate" (= our MT) and "matchdc" (singular perturbation: the dropped
    modes' DC gain is kept);
and the modes of K by |lambda| with the DC gain (Hankel-norm share) each carries, which is
why plain modal truncation gives the same error at every order from 5 to 10: the modes it
drops are fast but carry most of the controller's gain.

    .venv/bin/python scripts/check_reduction.py [--orders 5-10] [--json] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import sys

import control
import numpy as np


def modal_basis(K: control.StateSpace) -> tuple[control.StateSpace, np.ndarray]:
    """K in a real block-diagonal modal basis, states sorted by |lambda| ascending (pairs kept
    together); returns (Km, |lambda| per state)."""

    A, B, C, D = (np.asarray(M, float) for M in (K.A, K.B, K.C, K.D))
    lam, V = np.linalg.eig(A)
    order = np.argsort(np.abs(lam), kind="stable")
    cols, mags, used = [], [], set()
    for i in order:
        if i in used:
            continue
        used.add(i)
        v = V[:, i]
        if abs(lam[i].imag) > 1e-9 * max(1.0, abs(lam[i])):
            j = min((j for j in order if j not in used), key=lambda j: abs(lam[j] - np.conj(lam[i])))
            used.add(j)
            cols += [v.real, v.imag]
            mags += [abs(lam[i])] * 2
        else:
            cols.append(v.real)
            mags.append(abs(lam[i]))
    T = np.column_stack(cols)
    Ti = np.linalg.inv(T)
    return control.ss(Ti @ A @ T, Ti @ B, C @ T, D), np.array(mags)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--orders", default="5-10")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default=None, metavar="DIR", help="write reduce_check.png (error sigma_max vs f)")
    args = ap.parse_args(argv)
    lo, hi = (int(v) for v in args.orders.split("-"))
    from controllers.design import fullcar_hinf as fh
    from controllers.design import reduction as red

    print("check_reduction: H-inf synthesis ...", file=sys.stderr)
    design = fh.design_fullcar_hinf()
    K = design.K
    Km, mags = modal_basis(K)
    n = K.nstates
    kh = red.hankel_norm(K)
    # each mode's share: the DC gain and Hankel norm of its modal term
    modes = []
    k = 0
    while k < n:
        w = 2 if k + 1 < n and mags[k + 1] == mags[k] else 1
        idx = list(range(k, k + w))
        Ai = Km.A[np.ix_(idx, idx)]
        term = control.ss(Ai, Km.B[idx], Km.C[:, idx], np.zeros_like(Km.D))
        dc = float(np.linalg.norm(-Km.C[:, idx] @ np.linalg.solve(Ai, Km.B[idx]), 2))
        modes.append({"states": idx, "abs_lambda": float(mags[k]), "dc_gain": dc,
                      "hankel": float(red.hankel_norm(term)) if np.all(np.linalg.eigvals(Ai).real < 0) else None})
        k += w
    rows = []
    for order in range(hi, lo - 1, -1):
        elim = list(range(order, n))
        cand = {
            "ours_bt": red.reduce(K, order, "bt"),
            "pc_balred": control.balred(K, order, method="truncate"),
            "ours_mt": red.reduce(K, order, "mt"),
            "pc_modred_truncate": control.modred(Km, elim, method="truncate"),
            "pc_modred_matchdc": control.modred(Km, elim, method="matchdc"),
        }
        row = {"order": order}
        for name, Kk in cand.items():
            E = K - Kk
            g, _e = fh.loop_norms(design, Kk)
            row[name] = {"E_hankel": float(red.hankel_norm(E)), "E_hinf": float(red.hinf_norm(E)), "gamma": float(g)}
        rows.append(row)
    g20, _ = fh.loop_norms(design, K)
    out = {"K_hankel": kh, "gamma_20": g20, "modes": modes, "rows": rows}
    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        from pathlib import Path

        import matplotlib.pyplot as plt

        f = np.logspace(-1, 3, 400)
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for name, ls in (("ours_mt", "-"), ("pc_modred_truncate", ":"), ("pc_modred_matchdc", "--"),
                         ("ours_bt", "-"), ("pc_balred", ":")):
            Kk = {"ours_bt": red.reduce(K, 8, "bt"), "pc_balred": control.balred(K, 8, method="truncate"),
                  "ours_mt": red.reduce(K, 8, "mt"),
                  "pc_modred_truncate": control.modred(Km, list(range(8, n)), method="truncate"),
                  "pc_modred_matchdc": control.modred(Km, list(range(8, n)), method="matchdc")}[name]
            ax.loglog(f, fh.error_sigma_max(K, Kk, f), ls=ls, label=name)
        ax.set_xlabel("f [Hz]")
        ax.set_ylabel("sigma_max(K - K8)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title("order-8 reduction error: ours vs python-control")
        Path(args.out).mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(Path(args.out) / "reduce_check.png", dpi=100)
        out["plot"] = str(Path(args.out) / "reduce_check.png")
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"K: order {n}, ||K||_H {kh:.1f}, gamma_20 {g20:.4f}")
    print("modes by |lambda| (slowest first): |lambda| [rad/s], DC gain, Hankel norm of the modal term")
    for m in modes:
        print(f"  states {m['states']}: |lambda| {m['abs_lambda']:10.3g}  DC {m['dc_gain']:10.4g}  "
              f"H {m['hankel'] if m['hankel'] is None else format(m['hankel'], '.4g')}")
    names = ("ours_bt", "pc_balred", "ours_mt", "pc_modred_truncate", "pc_modred_matchdc")
    print(f"{'order':>5} " + " ".join(f"{n_:>28}" for n_ in names))
    print(f"{'':>5} " + " ".join(f"{'||E||_H  ||E||_inf  gamma':>28}" for _ in names))
    for r in rows:
        print(f"{r['order']:>5} " + " ".join(
            f"{r[n_]['E_hankel']:9.1f} {r[n_]['E_hinf']:9.1f} {r[n_]['gamma']:8.4f}" for n_ in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
