"""The Cramer-Rao bound of each task, and the output-error estimator's theory (docs/theory.md
§8).

A task's data are an output-error model: ``y_m = B/A(theta) u + v`` with ``A = sum_i theta_i
psi_i`` and white Gaussian ``v`` of variance sigma^2.  In closed loop ``u(k)`` depends on the
noise up to ``k`` but the model output ``y(k)`` on inputs before ``k`` only (``B(0) = 0``), so
the likelihood factors sample by sample and the Fisher information of ``(theta, d)`` is

    F = J^T J / sigma^2,      J = d y / d(theta, d(start - 1))

along the noise-free loop, ``d`` the plant's state at the task start (its output's
differences, nuisance parameters estimated with theta).  The bound of theta is the theta
block of ``F^-1``: ``sigma^2 [(J^T J)^-1]_theta``, solved here as the Schur complement by
SVD and QR of the column-scaled blocks (no normal equations).  It exists where the model is
right, i.e. where the basis spans the plant (``A = G^T theta0``); elsewhere the output-error
estimate converges to a best fit and no bound applies (NaN).
"""

from __future__ import annotations

import numpy as np

from ffopt.kernel.output_error import alpha_of, initial_differences, oe_response
from ffopt.simulation.experiment import PreparedLoop
from ffopt.theory.responses import BiasPrediction, deterministic_response, loop_responses


def bound_applies(loop: PreparedLoop) -> bool:
    """Whether the bound exists: a fixed plant in the span of the basis (theta0 exists) and
    the basis in difference form (every basis function has one)."""
    ff = loop.feedforward
    return (ff.theta_true is not None and ff.difference_basis is not None
            and ff.denominator is not None and not loop.changes)  # fmt: skip


def task_jacobians(loop: PreparedLoop, in_use: np.ndarray) -> list[np.ndarray]:
    """``J = dy/d(theta, d)`` of each task (N_task, n_a + n) at theta0, along the noise-free
    loop with ``in_use[task]`` (n_tasks, n_a) in the feedforward."""
    ff = loop.feedforward
    theta0 = ff.theta_true.theta
    gw = ff.difference_basis
    n = gw.shape[1] - 1
    y_det, _ = deterministic_response(loop, in_use, loop_responses(loop))
    x = np.convolve(y_det, ff.denominator)[: y_det.size]  # B(q) u = a(q) y0 exactly
    padded = np.concatenate([np.zeros(n), y_det])  # at rest before the record
    alpha = alpha_of(gw, theta0)
    starts = loop.reference.task_starts
    out = []
    for j in range(starts.size - 1):
        lo, hi = int(starts[j]), int(starts[j + 1])
        x0 = initial_differences(padded[lo : lo + n].copy(), n)
        _, jac = oe_response(alpha, gw, np.ascontiguousarray(x[lo:hi]), x0)
        out.append(jac)
    return out


def theta_information_inverse(jac: np.ndarray, n_a: int) -> np.ndarray:
    """The theta block of ``(J^T J)^-1``, ``(J_theta'^T J_theta')^-1`` with ``J_theta'`` the
    theta columns with their projection on the initial-state columns removed (the Schur
    complement, by SVD and QR of column-scaled blocks: no normal equations).  Initial-state
    directions the task cannot tell apart (a basis richer than the plant: a model order the
    data do not fix) drop out instead of making it singular."""
    j_theta, j_state = jac[:, :n_a], jac[:, n_a:]
    if j_state.shape[1]:
        scale = np.linalg.norm(j_state, axis=0)
        u, sv, _ = np.linalg.svd(j_state / np.where(scale > 0, scale, 1.0), full_matrices=False)
        u = u[:, sv > 1e-12 * sv[0]] if sv.size and sv[0] > 0 else u[:, :0]
        j_theta = j_theta - u @ (u.T @ j_theta)
    scale = np.linalg.norm(j_theta, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    r = np.linalg.qr(j_theta / scale, mode="r")
    r_inv = np.linalg.solve(r, np.eye(r.shape[0]))
    return (r_inv @ r_inv.T) / np.outer(scale, scale)


def cramer_rao_std(loop: PreparedLoop, variance: float, in_use: np.ndarray) -> np.ndarray:
    """The Cramer-Rao bound of each task's theta as a standard deviation, (n_tasks, n_a):
    ``sqrt(sigma^2 diag[(J^T J)^-1]_theta)`` (module docstring); NaN where none applies."""
    n_tasks, n_a = loop.reference.n_tasks, loop.n_params
    if not bound_applies(loop):
        return np.full((n_tasks, n_a), np.nan)
    out = np.empty((n_tasks, n_a))
    for j, jac in enumerate(task_jacobians(loop, in_use)):
        with np.errstate(all="ignore"):
            try:
                cov = theta_information_inverse(jac, n_a)
            except np.linalg.LinAlgError:  # a parameter the task does not excite
                out[j] = np.inf
                continue
        out[j] = np.sqrt(variance * np.diag(cov))
    return out


def in_use_after(loop: PreparedLoop, estimates: np.ndarray) -> np.ndarray:
    """The feedforward in use during each batch task: theta_init, then each task's estimate
    (n_tasks, n_a)."""
    out = np.empty((loop.reference.n_tasks, loop.n_params))
    out[0] = loop.feedforward.theta_init
    out[1:] = estimates[:-1]
    return out


def run_bound(result) -> np.ndarray | None:
    """The Cramer-Rao bound of each task of a run (:class:`ffopt.simulation.RunResult`), with
    the run's own estimates in use (the bound given the data's feedforward; within a task of
    an online estimator the feedforward in force at its start stands for it); None where no
    bound applies or the estimator does not estimate."""
    loop = result.loop
    if not loop.experiment.estimator.estimates or not bound_applies(loop):
        return None
    in_use = in_use_after(loop, result.tasks.theta)
    return cramer_rao_std(loop, float(loop.experiment.noise_variance), in_use)


def predict_batch_oe(loop: PreparedLoop, variance: float, spread: bool = True) -> BiasPrediction:
    """Procedure 1 with the output-error estimate: the maximum-likelihood estimate is
    consistent (mean theta0) and efficient, so to first order its spread is the bound, with
    theta0 in use after the first task.  NaN where the basis does not span the plant."""
    n_tasks, n_a = loop.reference.n_tasks, loop.n_params
    nan = np.full((n_tasks, n_a), np.nan)
    if not bound_applies(loop):
        why = ("no theory for output error where the basis does not span the plant: the model "
               "is wrong, no bound exists, and its sandwich spread is not computed")  # fmt: skip
        return BiasPrediction(nan, nan, np.full(n_a, np.nan), note=why)
    theta0 = loop.feedforward.theta_true.theta
    mean = np.tile(theta0, (n_tasks, 1))
    std = cramer_rao_std(loop, variance, in_use_after(loop, mean)) if spread else nan
    return BiasPrediction(mean, std, theta0)
