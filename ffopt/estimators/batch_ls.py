"""Batch-to-batch least squares, paper Procedure 1 and eq. (20).

After task j, ``theta^{j+1} = (Phi^T Phi)^-1 Phi^T Ubar`` from that task's data only; the new
parameter is used throughout task j+1.  When ``Phi^T Phi`` is singular (no excitation) the
previous estimate is kept and the task is flagged.

Per sample the estimator only accumulates ``Phi^T Phi`` and ``Phi^T Ubar``
(:func:`batch_accumulate`, twin :func:`accumulate`); the solve runs once per task.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorDefaults
from ffopt.kernel.layout import FLAG_SINGULAR
from ffopt.kernel.linalg import SINGULAR_RCOND, solve_normal_equations
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    lane_theta,
    mark_failures,
    next_task,
    plant_and_measure,
    record_regressors,
    record_theta,
    regressors,
    stage,
)


@dataclass(frozen=True)
class BatchLeastSquares(EstimatorDefaults):
    mode: ClassVar[str] = "batch"
    method: ClassVar[str] = "ls"
    label: ClassVar[str] = "batch-to-batch least squares (Procedure 1)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar"})
    estimates: ClassVar[bool] = True

    def driver(self):
        return drive_batch_ls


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


def accumulate(
    normal: np.ndarray, rhs: np.ndarray, phi: np.ndarray, ubar: float
) -> tuple[np.ndarray, np.ndarray]:
    """One sample into ``Phi^T Phi`` and ``Phi^T Ubar`` (state in, state out): the plain twin of
    :func:`batch_accumulate`, same arithmetic."""
    return normal + np.outer(phi, phi), rhs + phi * ubar


@stage
def batch_accumulate(n_lanes, normal, rhs, phi, ubar):
    """``Phi^T Phi += phi phi^T``, ``Phi^T Ubar += phi ubar`` for every lane ((n_a, n_a, R),
    (n_a, R))."""
    n_params = phi.shape[0]
    for i in range(n_params):
        for r in range(n_lanes):
            rhs[i, r] += phi[i, r] * ubar[r]
        for j in range(n_params):
            for r in range(n_lanes):
                normal[i, j, r] += phi[i, r] * phi[j, r]


@stage
def batch_solve(theta, normal, rhs, flags, task):
    """Eq. (20) for every lane after its task; singular lanes keep theta and are flagged.
    Resets the sums for the next task."""
    for r in range(theta.shape[1]):
        estimate = theta[:, r].copy()
        if solve_normal_equations(normal[:, :, r].copy(), rhs[:, r].copy(), estimate):
            theta[:, r] = estimate
        else:
            flags[r, task] |= FLAG_SINGULAR
        normal[:, :, r] = 0.0
        rhs[:, r] = 0.0


@nb.njit(cache=True, error_model="numpy")
def drive_batch_ls(c, d, s, traces, tasks, settings, changes):
    """Procedure 1: the loop of Fig. 1 with LS sums per sample and eq. (20) after each task."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    record = traces.theta.shape[0] == n_samples
    n_taps = len(c.basis[0])
    theta = lane_theta(c.theta_init, n_lanes)
    phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    normal = np.zeros((n_params, n_params, n_lanes))  # Phi^T Phi of the current task
    rhs = np.zeros((n_params, n_lanes))  # Phi^T Ubar
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    tasks.failed_at[:] = -1
    n_failed = 0
    task = 0
    task_end = d.task_starts[1]
    for k in range(n_samples):
        m = d.history + k
        now = m & d.mask
        plant_and_measure(n_lanes, c, d, s, k, m, now, changes)
        feedback(n_lanes, c, s, m, now, d.mask)
        regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s.y_m, s.u, m, d.mask, phi, ubar)
        batch_accumulate(n_lanes, normal, rhs, phi, ubar)
        if record:
            record_regressors(n_params, n_lanes, traces, k, phi, ubar)
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)
        if record:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
            if n_failed == n_lanes:
                return n_failed
        if k + 1 == task_end:
            batch_solve(theta, normal, rhs, tasks.flags, task)
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed
