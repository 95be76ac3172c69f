"""Controller order reduction (section 4.6.3): balanced truncation (BT), modal truncation (MT)
and optimal Hankel-norm reduction (OHNR, Glover 1984).

slycot 0.7.1 does not wrap AB09CD, so OHNR is implemented here from a balanced realisation
and Glover's all-pass dilation (Zhou, Doyle and Glover, *Robust and Optimal Control*, 1996,
ch. 8, Theorem 8.1/8.6). Error bounds that the tests check:

- BT:   ||G - G_k||_inf <= 2 * sum_{j>k} sigma_j (distinct Hankel singular values);
- OHNR: ||G - G_k||_H = sigma_{k+1} exactly, and
        ||G - G_k||_inf <= sigma_{k+1} + 2 * sum_{j>k+r} sigma_j.

An unstable system is split into stable and anti-stable parts; only the stable part is
reduced and the anti-stable part is kept (the convention of MATLAB's ``balred``/``hankelmr``).
All functions accept and return ``control.StateSpace`` (continuous time).
"""
from __future__ import annotations

from collections.abc import Callable

import control
import numpy as np
import scipy.linalg as sla

__all__ = [
    "METHODS",
    "balanced_realization",
    "balanced_truncation",
    "hankel_norm",
    "hankel_norm_approximation",
    "hankel_singular_values",
    "hinf_norm",
    "modal_truncation",
    "reduce",
    "stable_antistable",
]


def _abcd(sys: control.StateSpace) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if not isinstance(sys, control.StateSpace):
        raise ValueError("expected a control.StateSpace")
    if sys.dt not in (0, None):
        raise ValueError("order reduction here is for continuous-time systems only")
    return (np.atleast_2d(np.asarray(sys.A, float)), np.atleast_2d(np.asarray(sys.B, float)),
            np.atleast_2d(np.asarray(sys.C, float)), np.atleast_2d(np.asarray(sys.D, float)))


def _ss(A, B, C, D) -> control.StateSpace:
    A = np.asarray(A, float).reshape(A.shape[0], A.shape[0]) if np.size(A) else np.zeros((0, 0))
    n = A.shape[0]
    D = np.atleast_2d(np.asarray(D, float))
    B = np.asarray(B, float).reshape(n, D.shape[1])
    C = np.asarray(C, float).reshape(D.shape[0], n)
    return control.ss(A, B, C, D)


def _psd_factor(W: np.ndarray) -> np.ndarray:
    """L with W = L L' for a symmetric positive semidefinite W (eigenvalue clipping)."""
    lam, Q = np.linalg.eigh(0.5 * (W + W.T))
    return Q * np.sqrt(np.clip(lam, 0.0, None))


def _gramian_factors(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cholesky factors Lc, Lo with Wc = Lc Lc', Wo = Lo Lo' (Hammarling's method via slycot
    SB03OD, accurate for tiny Hankel singular values; eigenvalue clipping as a fallback)."""
    n = A.shape[0]
    try:
        import slycot

        m, p = B.shape[1], C.shape[0]
        Bp = np.zeros((n, max(n, m)))
        Bp[:, :m] = B
        U, scale, _ = slycot.sb03od(n, m, A.copy(), np.zeros((n, n)), Bp, "C", trans="T")
        Lc = np.triu(U[:n, :n]) / scale
        Cp = np.zeros((max(n, p), n))
        Cp[:p] = C
        U, scale, _ = slycot.sb03od(n, p, A.copy(), np.zeros((n, n)), Cp, "C", trans="N")
        Lo = np.triu(U[:n, :n]).T / scale
        return Lc, Lo
    except Exception:  # slycot missing or SB03OD failure: plain Lyapunov + eigh
        Wc = sla.solve_continuous_lyapunov(A, -B @ B.T)
        Wo = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
        return _psd_factor(Wc), _psd_factor(Wo)


def stable_antistable(sys: control.StateSpace) -> tuple[control.StateSpace, control.StateSpace]:
    """Additive split G = G_s + G_u; G_s has the poles with Re < 0 and carries D, G_u is
    strictly proper with the poles Re >= 0 (ordered real Schur form + Sylvester decoupling)."""
    A, B, C, D = _abcd(sys)
    n = A.shape[0]
    if n == 0:
        return sys, _ss(np.zeros((0, 0)), np.zeros((0, B.shape[1])), np.zeros((C.shape[0], 0)),
                        np.zeros_like(D))
    T, Z, ns = sla.schur(A, output="real", sort="lhp")
    return _split_schur(T, Z, ns, B, C, D)


def _split_schur(T, Z, k, B, C, D):
    """Decouple an ordered real Schur form (first k states kept) into two subsystems."""
    n = T.shape[0]
    Bz, Cz = Z.T @ B, C @ Z
    A11, A12, A22 = T[:k, :k], T[:k, k:], T[k:, k:]
    if 0 < k < n:
        X = sla.solve_sylvester(A11, -A22, -A12)
    else:
        X = np.zeros((k, n - k))
    B1 = Bz[:k] - X @ Bz[k:]
    C2 = Cz[:, :k] @ X + Cz[:, k:]
    first = _ss(A11, B1, Cz[:, :k], D)
    second = _ss(A22, Bz[k:], C2, np.zeros_like(D))
    return first, second


def _require_stable(A: np.ndarray, what: str) -> None:
    if A.size and np.max(np.linalg.eigvals(A).real) >= 0:
        raise ValueError(f"{what} needs a stable system (split it with stable_antistable first)")


def hankel_singular_values(sys: control.StateSpace) -> np.ndarray:
    """Hankel singular values of a stable system, descending (sqrt of eig(Wc Wo))."""
    A, B, C, _ = _abcd(sys)
    _require_stable(A, "hankel_singular_values")
    if A.shape[0] == 0:
        return np.zeros(0)
    Lc, Lo = _gramian_factors(A, B, C)
    s = np.linalg.svd(Lo.T @ Lc, compute_uv=False)
    return np.sort(s)[::-1]


def hankel_norm(sys: control.StateSpace) -> float:
    """Hankel norm ||G||_H = sigma_1 of the stable part of G (0 for a static gain)."""
    Gs, _ = stable_antistable(sys)
    hsv = hankel_singular_values(Gs)
    return float(hsv[0]) if hsv.size else 0.0


def hinf_norm(sys: control.StateSpace) -> float:
    """H-infinity (L-infinity for a system with no imaginary-axis poles) norm."""
    A, _, _, D = _abcd(sys)
    if A.shape[0] == 0:
        return float(np.linalg.norm(D, 2))
    gpeak, _ = control.linfnorm(sys)
    return float(gpeak)


def balanced_realization(sys: control.StateSpace, tol: float = 1e-12
                         ) -> tuple[control.StateSpace, np.ndarray]:
    """Square-root balanced realisation of a stable system; states with Hankel singular value
    below tol * sigma_1 (uncontrollable or unobservable) are removed. Returns (Gb, sigma)."""
    A, B, C, D = _abcd(sys)
    _require_stable(A, "balanced_realization")
    if A.shape[0] == 0:
        return sys, np.zeros(0)
    Lc, Lo = _gramian_factors(A, B, C)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    keep = s > tol * (s[0] if s.size else 1.0)
    U, s, V = U[:, keep], s[keep], Vt[keep].T
    Si = 1.0 / np.sqrt(s)
    T = Lc @ V * Si           # x = T xb
    Ti = (Si[:, None] * U.T) @ Lo.T
    return _ss(Ti @ A @ T, Ti @ B, C @ T, D), s


def _distinct_tail_sum(sigma: np.ndarray, k: int, rtol: float = 1e-9) -> float:
    """Sum of the distinct values among sigma[k:] (equal values counted once)."""
    tail, total, last = sigma[k:], 0.0, None
    for v in tail:
        if last is None or abs(v - last) > rtol * max(sigma[0], 1e-300):
            total += v
            last = v
    return float(total)


def _bt_stable(Gs: control.StateSpace, order: int) -> control.StateSpace:
    Gb, _ = balanced_realization(Gs)
    A, B, C, D = _abcd(Gb)
    k = min(order, A.shape[0])
    return _ss(A[:k, :k], B[:k], C[:, :k], D)


def _mt_stable(Gs: control.StateSpace, order: int) -> control.StateSpace:
    """Keep the `order` slowest modes (smallest |lambda|; conjugate pairs kept together)."""
    A, B, C, D = _abcd(Gs)
    n = A.shape[0]
    if order >= n:
        return Gs
    lam = np.linalg.eigvals(A)
    modes: list[tuple[float, list[complex]]] = []
    used = np.zeros(n, bool)
    for i in np.argsort(np.abs(lam)):
        if used[i]:
            continue
        used[i] = True
        group = [lam[i]]
        if abs(lam[i].imag) > 1e-9 * max(1.0, abs(lam[i])):
            j = min((j for j in range(n) if not used[j]), key=lambda j: abs(lam[j] - np.conj(lam[i])))
            used[j] = True
            group.append(lam[j])
        modes.append((abs(lam[i]), group))
    kept: list[complex] = []
    for _, group in modes:
        if len(kept) + len(group) <= order:
            kept.extend(group)
    kept_arr = np.array(kept)

    def select(re: float, im: float) -> bool:
        x = complex(re, im)
        return bool(kept_arr.size) and bool(np.min(np.abs(kept_arr - x)) < 1e-6 * max(1.0, abs(x)))

    T, Z, k = sla.schur(A, output="real", sort=select)
    kept_sys, _ = _split_schur(T, Z, k, B, C, D)
    return kept_sys


def _dilation_unitary(B2: np.ndarray, C2: np.ndarray) -> np.ndarray:
    """U with B2 = -C2' U (solvable since B2 B2' = C2' C2 in a balanced realisation).

    For a square system U is completed to a unitary matrix, so that G - G_hat is exactly
    sigma_{k+1} times an all-pass (ZDG Theorem 8.6); otherwise the minimum-norm solution."""
    U0 = -np.linalg.pinv(C2.T) @ B2
    p, m = C2.shape[0], B2.shape[1]
    if p != m:
        return U0
    Uc, sc, Vct = np.linalg.svd(C2.T)            # C2' = Uc diag(sc) Vc'
    rank = int(np.sum(sc > 1e-12 * max(sc[0], 1e-300)))
    Vc = Vct.T
    Z = (Uc[:, :rank].T @ B2) / sc[:rank, None]   # rows orthonormal
    Q, _ = np.linalg.qr(np.hstack([Z.T, np.eye(m)]))
    Zperp = Q[:, rank:m].T
    return -(Vc[:, :rank] @ Z + Vc[:, rank:] @ Zperp)


def _hankel_stable(Gs: control.StateSpace, order: int, rtol: float = 1e-9) -> control.StateSpace:
    """Glover's optimal Hankel-norm approximation of a stable system (ZDG Theorem 8.6)."""
    Gb, s = balanced_realization(Gs)
    A, B, C, D = _abcd(Gb)
    n = A.shape[0]
    k = order
    if k >= n:
        return Gb
    sig = s[k]
    same = np.abs(s - sig) <= rtol * s[0]
    if k > 0 and same[k - 1]:
        raise ValueError(f"order {k} splits a repeated Hankel singular value {sig:.6g}; "
                         "choose another order")
    idx2 = np.flatnonzero(same)          # the sigma_{k+1} block (multiplicity r)
    idx1 = np.flatnonzero(~same)
    r = idx2.size
    A11, A12 = A[np.ix_(idx1, idx1)], A[np.ix_(idx1, idx2)]
    B1, B2 = B[idx1], B[idx2]
    C1, C2 = C[:, idx1], C[:, idx2]
    S1 = np.diag(s[idx1])
    U = _dilation_unitary(B2, C2)
    Gam = S1 @ S1 - sig**2 * np.eye(n - r)
    Ah = np.linalg.solve(Gam, sig**2 * A11.T + S1 @ A11 @ S1 - sig * C1.T @ U @ B1.T)
    Bh = np.linalg.solve(Gam, S1 @ B1 + sig * C1.T @ U)
    Ch = C1 @ S1 + sig * U @ B1.T
    Dh = D - sig * U
    del A12
    stable, _ = stable_antistable(_ss(Ah, Bh, Ch, Dh))
    if stable.nstates != k:
        raise ValueError(f"Hankel approximation produced {stable.nstates} stable states, "
                         f"expected {k} (ill-conditioned Hankel singular values)")
    return stable


METHODS: dict[str, Callable[[control.StateSpace, int], control.StateSpace]] = {
    "ohnr": _hankel_stable,
    "bt": _bt_stable,
    "mt": _mt_stable,
}


def reduce(sys: control.StateSpace, order: int, method: str = "ohnr") -> control.StateSpace:
    """Reduce `sys` to `order` states by `method` in METHODS ('ohnr', 'bt', 'mt').

    The anti-stable part (poles with Re >= 0) is kept whole; the stable part is reduced to
    order - (number of anti-stable poles)."""
    try:
        hook = METHODS[method]
    except KeyError:
        raise ValueError(f"unknown reduction method {method!r}; known: {', '.join(METHODS)}") from None
    if order < 0:
        raise ValueError("order must be >= 0")
    Gs, Gu = stable_antistable(sys)
    nu = Gu.nstates
    if order < nu:
        raise ValueError(f"order {order} is below the {nu} anti-stable poles of the system")
    reduced = hook(Gs, order - nu)
    if nu:
        reduced = control.parallel(reduced, Gu)
    return reduced


def balanced_truncation(sys: control.StateSpace, order: int) -> control.StateSpace:
    """Balanced truncation to `order` states (see module docstring for the bound)."""
    return reduce(sys, order, "bt")


def modal_truncation(sys: control.StateSpace, order: int) -> control.StateSpace:
    """Modal truncation keeping the slowest `order` modes (the chapter's MT, 4.6.3.2)."""
    return reduce(sys, order, "mt")


def hankel_norm_approximation(sys: control.StateSpace, order: int) -> control.StateSpace:
    """Optimal Hankel-norm approximation (Glover) to `order` states (the chapter's OHNR)."""
    return reduce(sys, order, "ohnr")


def bt_error_bound(sys: control.StateSpace, order: int) -> float:
    """2 * sum of the distinct truncated Hankel singular values of the stable part."""
    Gs, Gu = stable_antistable(sys)
    s = hankel_singular_values(Gs)
    return 2.0 * _distinct_tail_sum(s, order - Gu.nstates)


def ohnr_error_bounds(sys: control.StateSpace, order: int) -> tuple[float, float]:
    """(Hankel-norm error sigma_{k+1}, H-inf bound sigma_{k+1} + 2 * sum_{j>k+r} sigma_j)."""
    Gs, Gu = stable_antistable(sys)
    s = hankel_singular_values(Gs)
    k = order - Gu.nstates
    if k >= s.size:
        return 0.0, 0.0
    sig = s[k]
    r = int(np.sum(np.abs(s - sig) <= 1e-9 * s[0]))
    return float(sig), float(sig + 2.0 * _distinct_tail_sum(s, k + r))
