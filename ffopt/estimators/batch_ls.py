"""Batch-to-batch least squares, paper Procedure 1 and eq. (20).

After task j, ``theta^{j+1} = (Phi^T Phi)^-1 Phi^T Ubar`` from that task's data only; the new
parameter is used throughout task j+1.  When ``Phi^T Phi`` is singular (no excitation) the
previous estimate is kept and the task is flagged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorCode

#: Reciprocal condition number (of the diagonally scaled normal matrix) below which
#: ``Phi^T Phi`` counts as singular.
SINGULAR_RCOND = 1e-12


@dataclass(frozen=True)
class BatchLeastSquares:
    code: ClassVar[EstimatorCode] = EstimatorCode.BATCH_LS
    label: ClassVar[str] = "batch-to-batch least squares (Procedure 1)"

    def kernel_arguments(self, n_params: int) -> tuple[np.ndarray, float, float, int]:
        return np.zeros((n_params, n_params)), 1.0, np.inf, 0


def least_squares(phi: np.ndarray, ubar: np.ndarray) -> np.ndarray | None:
    """Eq. (20) by a QR-based solve; ``None`` when ``Phi`` lacks full column rank.

    ``phi`` is (N, n_a), ``ubar`` (N,).  Columns are scaled to unit norm first, since basis
    columns (acceleration, jerk, snap at 1 ms) differ by orders of magnitude.
    """
    scale = np.linalg.norm(phi, axis=0)
    if np.any(scale == 0.0):
        return None
    theta_scaled, _, rank, sv = np.linalg.lstsq(phi / scale, ubar, rcond=None)
    if rank < phi.shape[1] or sv[-1] ** 2 < SINGULAR_RCOND * sv[0] ** 2:
        return None
    return theta_scaled / scale


@nb.njit(cache=True)
def solve_normal_equations(normal: np.ndarray, rhs: np.ndarray, theta_out: np.ndarray) -> bool:
    """Solve ``normal theta = rhs`` into ``theta_out``; False (untouched) when singular.

    ``normal = Phi^T Phi`` and ``rhs = Phi^T Ubar`` accumulated by the kernel; singularity is
    judged on the diagonally scaled matrix so that basis scaling does not matter.
    """
    n = rhs.size
    d = np.empty(n)
    for i in range(n):
        if not normal[i, i] > 0.0:
            return False
        d[i] = 1.0 / np.sqrt(normal[i, i])
    scaled = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            scaled[i, j] = normal[i, j] * d[i] * d[j]
    eig = np.linalg.eigvalsh(scaled)
    if not eig[0] > SINGULAR_RCOND * eig[-1]:
        return False
    sol = np.linalg.solve(scaled, rhs * d)
    for i in range(n):
        if not np.isfinite(sol[i]):
            return False
    for i in range(n):
        theta_out[i] = sol[i] * d[i]
    return True
