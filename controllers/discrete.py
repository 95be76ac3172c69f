"""Exact discretisation of x' = A x + B u at a sample time dt: the one place it is written.

``zoh`` holds u constant over the sample (zero-order hold); ``foh`` takes u linear over the
sample (first-order hold, exact for ramps). Both read the matrix exponential of one block
matrix (Van Loan's method); python-control's ``c2d(..., "zoh")`` gives the same matrices.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) = (e^{A dt}, int_0^dt e^{A s} ds B): x[k+1] = Phi x[k] + Gamma u[k]."""
    n, m = A.shape[0], B.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    E = scipy.linalg.expm(aug * dt)
    return E[:n, :n], E[:n, n:]


def foh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gamma0, Gamma1) for u linear over the sample, u(t_k + s) = u[k] + s/dt (u[k+1] - u[k]):

    x[k+1] = Phi x[k] + Gamma0 u[k] + Gamma1 (u[k+1] - u[k]). Gamma0 is the ZOH input matrix.
    """
    n, m = A.shape[0], B.shape[1]
    block = np.zeros((n + 2 * m, n + 2 * m))
    block[:n, :n] = A * dt
    block[:n, n:n + m] = B * dt
    block[n:n + m, n + m:] = np.eye(m)
    phi = scipy.linalg.expm(block)
    return phi[:n, :n], phi[:n, n:n + m], phi[:n, n + m:]
