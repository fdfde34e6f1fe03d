"""Small dense solves for the compiled kernel, written out so that it needs no LAPACK (and no
scipy import at start-up): the batch solution of eq. (20) and the paper's initial window
``P(t0) = (Phi^T Phi)^-1``.  One lane at a time; called once per task, not per sample.
"""

from __future__ import annotations

import numba as nb
import numpy as np

#: ``Phi^T Phi`` counts as singular when, scaled to unit diagonal, a Cholesky pivot falls
#: below this value (the smallest pivot bounds the smallest eigenvalue from above).
SINGULAR_RCOND = 1e-12


@nb.njit(cache=True, error_model="numpy")
def cholesky_scaled(normal: np.ndarray, d: np.ndarray, factor: np.ndarray) -> bool:
    """Cholesky factor of ``D normal D`` with ``D = diag(normal)^-1/2``, into ``d`` and ``factor``.

    False when a pivot is below :data:`SINGULAR_RCOND` (singular for our purpose).  Written out
    so that the kernel needs no LAPACK (and no scipy import at start-up).
    """
    n = d.size
    for i in range(n):
        if not normal[i, i] > 0.0:
            return False
        d[i] = 1.0 / np.sqrt(normal[i, i])
    for j in range(n):
        acc = normal[j, j] * d[j] * d[j]
        for m in range(j):
            acc -= factor[j, m] * factor[j, m]
        if not acc > SINGULAR_RCOND:
            return False
        factor[j, j] = np.sqrt(acc)
        for i in range(j + 1, n):
            acc = normal[i, j] * d[i] * d[j]
            for m in range(j):
                acc -= factor[i, m] * factor[j, m]
            factor[i, j] = acc / factor[j, j]
    return True


@nb.njit(cache=True, error_model="numpy")
def _cholesky_solve(factor: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    n = b.size
    for i in range(n):  # L z = b
        acc = b[i]
        for m in range(i):
            acc -= factor[i, m] * out[m]
        out[i] = acc / factor[i, i]
    for i in range(n - 1, -1, -1):  # L' x = z
        acc = out[i]
        for m in range(i + 1, n):
            acc -= factor[m, i] * out[m]
        out[i] = acc / factor[i, i]


@nb.njit(cache=True, error_model="numpy")
def solve_normal_equations(normal: np.ndarray, rhs: np.ndarray, theta_out: np.ndarray) -> bool:
    """Solve ``normal theta = rhs`` (eq. 20 from ``Phi^T Phi``, ``Phi^T Ubar``) into ``theta_out``.

    Returns False and leaves ``theta_out`` untouched when the matrix is singular.  Singularity is
    judged on the diagonally scaled matrix so that basis scaling does not matter.
    """
    n = rhs.size
    d = np.empty(n)
    factor = np.zeros((n, n))
    if not cholesky_scaled(normal, d, factor):
        return False
    sol = np.empty(n)
    _cholesky_solve(factor, rhs * d, sol)
    for i in range(n):
        if not np.isfinite(sol[i]):
            return False
    for i in range(n):
        theta_out[i] = sol[i] * d[i]
    return True


@nb.njit(cache=True, error_model="numpy")
def inverse_normal_matrix(normal: np.ndarray, out: np.ndarray) -> bool:
    """``out = normal^-1`` via the scaled Cholesky factor; False when singular."""
    n = normal.shape[0]
    d = np.empty(n)
    factor = np.zeros((n, n))
    if not cholesky_scaled(normal, d, factor):
        return False
    unit = np.zeros(n)
    col = np.empty(n)
    for j in range(n):
        unit[:] = 0.0
        unit[j] = d[j]
        _cholesky_solve(factor, unit, col)
        for i in range(n):
            out[i, j] = col[i] * d[i]
    return True


@nb.njit(cache=True, error_model="numpy")
def solve_general(matrix: np.ndarray, rhs: np.ndarray, theta_out: np.ndarray) -> bool:
    """Solve ``matrix theta = rhs`` for a square, not necessarily symmetric matrix (batch IV:
    ``Z^T Phi theta = Z^T Ubar``) into ``theta_out``; False (``theta_out`` untouched) when it is
    singular for our purpose.

    Rows, then columns, are scaled to unit largest magnitude (so that basis scaling does not
    matter), then LU with partial pivoting; singular when a pivot falls below
    :data:`SINGULAR_RCOND` or the solution is not finite.  ``matrix`` and ``rhs`` are
    overwritten.
    """
    n = rhs.size
    col_scale = np.ones(n)
    for i in range(n):
        big = 0.0
        for j in range(n):
            big = max(big, abs(matrix[i, j]))
        if not big > 0.0:
            return False
        for j in range(n):
            matrix[i, j] /= big
        rhs[i] /= big
    for j in range(n):
        big = 0.0
        for i in range(n):
            big = max(big, abs(matrix[i, j]))
        if not big > 0.0:
            return False
        col_scale[j] = 1.0 / big
        for i in range(n):
            matrix[i, j] *= col_scale[j]
    for c in range(n):  # LU with partial pivoting, applied to rhs as we go
        p = c
        for i in range(c + 1, n):
            if abs(matrix[i, c]) > abs(matrix[p, c]):
                p = i
        if not abs(matrix[p, c]) > SINGULAR_RCOND:
            return False
        if p != c:
            for j in range(n):
                matrix[c, j], matrix[p, j] = matrix[p, j], matrix[c, j]
            rhs[c], rhs[p] = rhs[p], rhs[c]
        for i in range(c + 1, n):
            f = matrix[i, c] / matrix[c, c]
            for j in range(c, n):
                matrix[i, j] -= f * matrix[c, j]
            rhs[i] -= f * rhs[c]
    sol = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = rhs[i]
        for j in range(i + 1, n):
            acc -= matrix[i, j] * sol[j]
        sol[i] = acc / matrix[i, i]
    for i in range(n):
        if not np.isfinite(sol[i]):
            return False
    for i in range(n):
        theta_out[i] = sol[i] * col_scale[i]
    return True
