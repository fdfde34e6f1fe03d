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

import numpy as np

from ffopt.estimators.base import EstimatorDefaults
from ffopt.kernel.driver import instantiate, no_occasional
from ffopt.kernel.fused import LaneStep, no_lines, regressor_lines
from ffopt.kernel.layout import FLAG_SINGULAR
from ffopt.kernel.linalg import SINGULAR_RCOND, solve_normal_equations
from ffopt.kernel.stages import record_regressors, regressors, stage


@dataclass(frozen=True)
class BatchLeastSquares(EstimatorDefaults):
    """Batch-to-batch least squares (Procedure 1): one estimate per task, used in the next."""

    mode: ClassVar[str] = "batch"
    method: ClassVar[str] = "ls"
    label: ClassVar[str] = "batch-to-batch least squares (Procedure 1)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar"})
    theory: ClassVar[str] = "ffopt.theory.bias:predict_batch_ls"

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
            for i in range(estimate.size):  # loops, not slices: see rls._lane_sums
                theta[i, r] = estimate[i]
        else:
            flags[r, task] |= FLAG_SINGULAR
        normal[:, :, r] = 0.0
        rhs[:, r] = 0.0


@stage
def start(n_params, n_lanes, settings):
    """``phi``, ``ubar`` and the task's sums ``Phi^T Phi`` (n_a, n_a, R), ``Phi^T Ubar``."""
    return (np.zeros((n_params, n_lanes)), np.zeros(n_lanes),
            np.zeros((n_params, n_params, n_lanes)), np.zeros((n_params, n_lanes)))  # fmt: skip


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """Stage 3: the regressors, then the LS sums of the task."""
    phi, ubar, normal, rhs = work
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    batch_accumulate(n_lanes, normal, rhs, phi, ubar)
    return False


@stage
def record(n_params, n_lanes, traces, k, work):
    record_regressors(n_params, n_lanes, traces, k, work[0], work[1])


@stage
def close(theta, work, flags, task, settings):
    """Eq. (20) from the task's sums (:func:`batch_solve`)."""
    batch_solve(theta, work[2], work[3], flags, task)


def fused_state(orders) -> list[tuple[str, str]]:
    """:func:`start` as lane arrays of the fused pass (:mod:`ffopt.kernel.fused`): the task's
    sums, an array per entry of ``Phi^T Phi`` and of ``Phi^T Ubar``."""
    n = orders.params
    return ([(f"normal{i}_{j}", "0.0") for i in range(n) for j in range(n)]
            + [(f"rhs{i}", "0.0") for i in range(n)])  # fmt: skip


def fused_start(orders) -> list[str]:
    """One lane's sums and estimate for :func:`batch_solve`'s solve, made once."""
    n = orders.params
    return [f"lane_normal = np.empty(({n}, {n}))", f"lane_rhs = np.empty({n})",
            f"lane_estimate = np.empty({n})"]  # fmt: skip


def fused_lane(orders) -> list[str]:
    """:func:`estimate` for lane ``r`` as lines of the fused pass: the regressors, then
    :func:`batch_accumulate`'s sums in its order."""
    n = orders.params
    lines = regressor_lines(orders)
    for i in range(n):
        lines.append(f"rhs{i}[r] += phi{i} * ubar")
        lines += [f"normal{i}_{j}[r] += phi{i} * phi{j}" for j in range(n)]
    return lines


def fused_close(orders) -> list[str]:
    """:func:`close` (:func:`batch_solve`, eq. 20) as lines: each lane's sums copied out, solved
    by the same compiled solve, then reset."""
    n = orders.params
    lines = ["for r in range(n_lanes):"]
    for i in range(n):
        lines += [f"    lane_normal[{i}, {j}] = normal{i}_{j}[r]" for j in range(n)]
        lines += [f"    lane_rhs[{i}] = rhs{i}[r]", f"    lane_estimate[{i}] = theta{i}[r]"]
    lines.append("    if solve_normal_equations(lane_normal, lane_rhs, lane_estimate):")
    lines += [f"        theta{i}[r] = lane_estimate[{i}]" for i in range(n)]
    lines += ["    else:", "        tasks.flags[r, task] |= FLAG_SINGULAR"]
    lines += [f"    normal{i}_{j}[r] = 0.0" for i in range(n) for j in range(n)]
    return lines + [f"    rhs{i}[r] = 0.0" for i in range(n)]


#: Stage 3 and the task's solve as lines of the fused pass, with what the solve's lines call.
FUSED = LaneStep(fused_state, fused_start, no_lines, fused_lane, fused_close,
                 {"solve_normal_equations": solve_normal_equations,
                  "FLAG_SINGULAR": FLAG_SINGULAR})  # fmt: skip
#: Procedure 1: the loop of Fig. 1 with LS sums per sample and eq. (20) after each task.
drive_batch_ls = instantiate("drive_batch_ls", globals(), start=start, estimate=estimate,
                             occasional=no_occasional, record=record, close=close,
                             lane_step=FUSED)  # fmt: skip
