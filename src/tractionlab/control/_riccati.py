"""The compiled kernels of :func:`tractionlab.control.convergence.lifted_norm` (imports numba).

The finite-horizon bounded-real test of a linear time-varying system
``xi(k+1) = A_k xi + B_k w``, ``y = C_k xi + D_k w``, ``xi(0) = 0``, ``k = 0..N-1``: is the 2-norm
of the map ``w -> y`` below ``sqrt(gamma2)``? The backward Riccati recursion of
``max sum ||y||^2 - gamma2 ||w||^2`` (dynamic programming),

    R_k = gamma2 I - D_k^T D_k - B_k^T X B_k,
    M_k = A_k^T X B_k + C_k^T D_k,
    X <- A_k^T X A_k + C_k^T C_k + M_k R_k^-1 M_k^T   (symmetrised),

from ``X = 0`` at ``k = N``: the norm is below ``sqrt(gamma2)`` if and only if ``R_k > 0`` at every
step. Two kernels with the same recursion:

* :func:`bounded_real_scalar` for one input (``r = 1``, the robot's case): ``R_k`` is a number,
  the recursion plain loops over the ``n`` states. It compiles in well under a second.
* :func:`bounded_real_matrix` for any ``r``: a symmetric eigenvalue test of ``R_k`` and a linear
  solve (numba's LAPACK bindings, several seconds to compile the first time).

The module is imported by :func:`~tractionlab.control.convergence.lifted_norm` when it is first
called, so importing tractionlab imports no numba; each kernel compiles (or loads numba's disk
cache) when it is first called.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["bounded_real_matrix", "bounded_real_scalar"]


@njit(cache=True)
def bounded_real_scalar(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma2: float) -> bool:
    """Test for one input (``r = 1``) whether the 2-norm is below ``sqrt(gamma2)`` (bounded real).

    Parameters
    ----------
    A : numpy.ndarray
        ``A_k``, ``(N, n, n)``.
    B : numpy.ndarray
        ``B_k``, ``(N, n, 1)``.
    C : numpy.ndarray
        ``C_k``, ``(N, 1, n)``.
    D : numpy.ndarray
        ``D_k``, ``(N, 1, 1)``.
    gamma2 : float
        The square of the tested norm ``gamma``.

    Returns
    -------
    bool
        True when ``R_k > 0`` at every step and ``X`` stays finite (the norm is below ``gamma``).
    """
    N, n = B.shape[0], B.shape[1]
    X = np.zeros((n, n))
    AX = np.empty((n, n))
    xb = np.empty(n)
    m = np.empty(n)
    for k in range(N - 1, -1, -1):
        d = D[k, 0, 0]
        for i in range(n):  # X B_k
            s = 0.0
            for j in range(n):
                s += X[i, j] * B[k, j, 0]
            xb[i] = s
        s = 0.0
        for i in range(n):  # B_k^T X B_k
            s += B[k, i, 0] * xb[i]
        rk = gamma2 - d * d - s
        if not (rk > 0.0):  # NaN included
            return False
        for i in range(n):  # M_k = A_k^T X B_k + C_k^T D_k
            s = 0.0
            for j in range(n):
                s += A[k, j, i] * xb[j]
            m[i] = s + C[k, 0, i] * d
        for i in range(n):  # A_k^T X
            for j in range(n):
                s = 0.0
                for q in range(n):
                    s += A[k, q, i] * X[q, j]
                AX[i, j] = s
        for i in range(n):  # X <- A_k^T X A_k + C_k^T C_k + M_k M_k^T / R_k (upper triangle, then mirrored)
            for j in range(i, n):
                s = 0.0
                t = 0.0
                for q in range(n):
                    s += AX[i, q] * A[k, q, j]
                    t += AX[j, q] * A[k, q, i]
                upper = s + C[k, 0, i] * C[k, 0, j] + m[i] * (m[j] / rk)
                lower = t + C[k, 0, j] * C[k, 0, i] + m[j] * (m[i] / rk)
                X[i, j] = 0.5 * (upper + lower)
                X[j, i] = X[i, j]
        for i in range(n):
            for j in range(n):
                if not np.isfinite(X[i, j]):
                    return False
    return True


@njit(cache=True)
def bounded_real_matrix(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma2: float) -> bool:
    """Test for any number of inputs ``r`` whether the 2-norm is below ``sqrt(gamma2)`` (bounded real).

    Parameters
    ----------
    A : numpy.ndarray
        ``A_k``, ``(N, n, n)``.
    B : numpy.ndarray
        ``B_k``, ``(N, n, r)``.
    C : numpy.ndarray
        ``C_k``, ``(N, r, n)``.
    D : numpy.ndarray
        ``D_k``, ``(N, r, r)``.
    gamma2 : float
        The square of the tested norm ``gamma``.

    Returns
    -------
    bool
        True when ``R_k`` is positive definite at every step and ``X`` stays finite.
    """
    N, n, r = B.shape
    X = np.zeros((n, n))
    eye = np.eye(r)
    for k in range(N - 1, -1, -1):
        Ak = A[k]
        Bk = B[k]
        Ck = C[k]
        Dk = D[k]
        XB = X @ Bk
        Rm = gamma2 * eye - Dk.T @ Dk - Bk.T @ XB
        Rm = 0.5 * (Rm + Rm.T)
        w = np.linalg.eigvalsh(Rm)
        if not (w[0] > 0.0):
            return False
        M = Ak.T @ XB + Ck.T @ Dk
        X = Ak.T @ X @ Ak + Ck.T @ Ck + M @ np.linalg.solve(Rm, M.T)
        X = 0.5 * (X + X.T)
        if not np.all(np.isfinite(X)):
            return False
    return True
