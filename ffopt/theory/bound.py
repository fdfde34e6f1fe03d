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
estimate converges to a best fit and no bound applies (NaN; its own first-order sandwich
spread is :func:`misspecified_spread`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ffopt.kernel.ahead import compile_in_child
from ffopt.kernel.output_error import (
    alpha_of,
    initial_differences,
    oe_response,
)
from ffopt.kernel.simulate import delta_response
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
    for j in range(starts.size - 1):  # one compiled call per task: one function to compile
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


def theta_information_inverses(jacs: np.ndarray, n_a: int) -> np.ndarray | None:
    """:func:`theta_information_inverse` of every task of a stack of Jacobians of one shape
    (T, N, n_a + n), in stacked LAPACK and BLAS calls: the same routine on each matrix, so the
    same numbers as task by task (tested), without numpy's per-call cost for each task (most
    of the bound's time for short tasks).  None where some task needs the per-task path (an
    initial-state direction dropped, or a singular or non-converging factorisation)."""
    j_theta, j_state = jacs[:, :, :n_a], jacs[:, :, n_a:]
    if j_state.shape[2]:
        scale = np.linalg.norm(j_state, axis=1)
        try:
            u, sv, _ = np.linalg.svd(j_state / np.where(scale > 0, scale, 1.0)[:, None, :],
                                     full_matrices=False)  # fmt: skip
        except np.linalg.LinAlgError:
            return None
        if not np.all(sv > 1e-12 * sv[:, :1]):  # a direction the per-task path drops
            return None
        # each matrix column-major, as the per-task path's selected columns are: BLAS then
        # sums in the same order (C-ordered columns moved results by an ulp)
        u = np.swapaxes(np.ascontiguousarray(np.swapaxes(u, 1, 2)), 1, 2)
        j_theta = j_theta - u @ (np.swapaxes(u, 1, 2) @ j_theta)
    scale = np.linalg.norm(j_theta, axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    r = np.linalg.qr(j_theta / scale[:, None, :], mode="r")
    try:
        r_inv = np.linalg.solve(r, np.broadcast_to(np.eye(n_a), r.shape))
    except np.linalg.LinAlgError:
        return None
    return (r_inv @ np.swapaxes(r_inv, 1, 2)) / (scale[:, :, None] * scale[:, None, :])


def cramer_rao_std(loop: PreparedLoop, variance: float, in_use: np.ndarray) -> np.ndarray:
    """The Cramer-Rao bound of each task's theta as a standard deviation, (n_tasks, n_a):
    ``sqrt(sigma^2 diag[(J^T J)^-1]_theta)`` (module docstring); NaN where none applies.
    Tasks of one length are solved together (:func:`theta_information_inverses`)."""
    n_tasks, n_a = loop.reference.n_tasks, loop.n_params
    if not bound_applies(loop):
        return np.full((n_tasks, n_a), np.nan)
    out = np.empty((n_tasks, n_a))
    jacs = task_jacobians(loop, in_use)
    groups: dict[tuple[int, ...], list[int]] = {}
    for j, jac in enumerate(jacs):
        groups.setdefault(jac.shape, []).append(j)
    for tasks in groups.values():
        with np.errstate(all="ignore"):
            covs = theta_information_inverses(np.stack([jacs[j] for j in tasks]), n_a)
        if covs is not None:
            out[tasks] = np.sqrt(variance * np.diagonal(covs, axis1=1, axis2=2))
            continue
        for j in tasks:  # task by task: drops unidentified directions, flags singular ones
            with np.errstate(all="ignore"):
                try:
                    cov = theta_information_inverse(jacs[j], n_a)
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
    if not bound_computed(loop):
        return None
    in_use = in_use_after(loop, result.tasks.theta)
    return cramer_rao_std(loop, float(loop.experiment.noise_variance), in_use)


#: The compiled functions of the bound: the loop's impulse responses (also the theory's),
#: the output-error response and its initial state.
BOUND_FUNCTIONS = (delta_response, initial_differences, oe_response)


def bound_computed(loop: PreparedLoop) -> bool:
    """Whether runs of ``loop`` get a bound: an estimator that estimates, and a bound that
    exists (:func:`bound_applies`)."""
    return loop.experiment.estimator.estimates and bound_applies(loop)


def compile_bound_ahead(loop: PreparedLoop) -> Callable[[], None]:
    """Where the cache lacks any of them, compile the functions :func:`run_bound` calls in a
    child process while this one compiles the run's driver (:mod:`ffopt.kernel.ahead`); returns
    the wait, to be called before :func:`run_bound`.  The bound of theta_init in every task
    needs the same compiled code as the run's."""
    if not bound_computed(loop):
        return lambda: None
    return compile_in_child(lambda: compile_bound(loop), BOUND_FUNCTIONS)


def compile_bound(loop: PreparedLoop) -> None:
    """Call every compiled function of the bound of ``loop`` (:data:`BOUND_FUNCTIONS`) with
    the argument types of :func:`run_bound`: the bound of theta_init in every task (nothing
    where no bound is computed)."""
    if bound_computed(loop):
        in_use = np.tile(np.asarray(loop.feedforward.theta_init, dtype=float),
                         (loop.reference.n_tasks, 1))  # fmt: skip
        cramer_rao_std(loop, 1.0, in_use)


#: The sweep's note where the output-error model is wrong.
MISSPECIFIED = (
    "output error where the basis does not span the plant: the theory's mean is the "
    "noise-free best fit and its spread a first-order sandwich, not a bound (no "
    "Cramer-Rao bound exists for a wrong model)"
)


def predict_batch_oe(loop: PreparedLoop, variance: float, spread: bool = True) -> BiasPrediction:
    """Procedure 1 with the output-error estimate.  Where the basis spans the plant the
    maximum-likelihood estimate is consistent (mean theta0) and efficient, so to first order
    its spread is the bound, with theta0 in use after the first task; where it does not, the
    noise-free best fit and its sandwich spread (:func:`misspecified_spread`, not a bound)."""
    n_tasks, n_a = loop.reference.n_tasks, loop.n_params
    nan = np.full((n_tasks, n_a), np.nan)
    ff = loop.feedforward
    if not bound_applies(loop):
        if ff.denominator is None or ff.difference_basis is None or loop.changes:
            return BiasPrediction(nan, nan, np.full(n_a, np.nan))
        mean, std = misspecified_spread(loop, variance, spread)
        return BiasPrediction(mean, std, np.full(n_a, np.nan), note=MISSPECIFIED)
    theta0 = loop.feedforward.theta_true.theta
    mean = np.tile(theta0, (n_tasks, 1))
    std = cramer_rao_std(loop, variance, in_use_after(loop, mean)) if spread else nan
    return BiasPrediction(mean, std, theta0)


def misspecified_spread(loop: PreparedLoop, variance: float,
                        spread: bool = True) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The output-error estimate where the basis does not span the plant: each task's
    noise-free fit ``p* = (theta*, d*)`` (the previous task's theta* in use) and its
    first-order spread, the sandwich ``sigma^2 H^-1 W W^T H^-1`` with ``H = J^T J`` at p* and
    ``W_i(n) = sum_k J_i(k) h_e(k - n)``: the output error's noise part is no longer white,
    ``e_v = S v - (a / A*)(S - 1) v`` per unit noise (``v`` exactly where ``A* = A``), plus
    what a task inherits from the estimate in use (``J Cov J^T``, as for LS).  Not a bound:
    the model is wrong, and the Hessian's residual term is left out."""
    from ffopt.kernel.output_error import fit_lanes
    from ffopt.theory.spread import correlation, propagated, sensitivity

    ff = loop.feedforward
    gw, a = ff.difference_basis, ff.denominator
    n = gw.shape[1] - 1
    n_tasks, n_a = loop.reference.n_tasks, loop.n_params
    starts = loop.reference.task_starts
    responses = loop_responses(loop)

    def fit(j, in_use, start):
        """Task j's noise-free fit with ``in_use``: (params, B(q) u, impulse response of S)."""
        y_det, s = deterministic_response(loop, in_use, responses)
        x = np.convolve(y_det, a)[: y_det.size]  # B(q) u = a(q) y0 exactly
        lo, hi = int(starts[j]), int(starts[j + 1])
        padded = np.concatenate([np.zeros(n), y_det])
        y_buf = np.ascontiguousarray(padded[lo : hi + n, None])
        x_buf = np.zeros((hi - lo + n, 1))
        x_buf[n:, 0] = x[lo:hi]
        theta = np.array(start, dtype=float)[:, None].copy()
        converged = np.zeros(1, dtype=np.bool_)
        params, _ = fit_lanes(gw, theta, x_buf, y_buf, n, hi - lo, 200, converged)
        return params[:, 0], x, s

    in_use = np.tile(ff.theta_init.astype(float), (n_tasks, 1))
    mean = np.empty((n_tasks, n_a))
    within = np.zeros((n_tasks, n_a, n_a))
    jacobians = np.zeros((n_tasks, n_a, n_a))
    start = ff.theta_projection.theta if ff.theta_projection is not None else ff.theta_init
    for j in range(n_tasks):
        params, x, s = fit(j, in_use, start)
        mean[j] = params[:n_a]
        if spread:
            lo, hi = int(starts[j]), int(starts[j + 1])
            alpha = alpha_of(gw, mean[j])
            _, jac = oe_response(alpha, gw, np.ascontiguousarray(x[lo:hi]),
                                 np.ascontiguousarray(params[n_a:]))  # fmt: skip
            unit = np.zeros(s.size)
            unit[0] = 1.0
            model_noise, _ = oe_response(alpha, gw, np.convolve(s - unit, a)[: s.size],
                                         np.zeros(n))  # fmt: skip
            h_e = s - model_noise  # the output error per unit noise
            full = np.zeros((hi, jac.shape[1]))
            full[lo:hi] = jac
            w = np.stack([correlation(full[:, i], h_e, lo, hi) for i in range(jac.shape[1])])
            h_inv = np.linalg.pinv(jac.T @ jac)
            within[j] = (variance * (h_inv @ (w @ w.T) @ h_inv))[:n_a, :n_a]
            if j > 0:  # the fit follows the estimate in use
                fitted = mean[j].copy()

                def mean_of(theta, j=j, start=fitted):
                    trial = in_use.copy()
                    trial[j:] = theta
                    return fit(j, trial, start)[0][:n_a]

                jacobians[j] = sensitivity(mean_of, in_use[j], mean[j])
        in_use[j + 1 :] = mean[j]
        start = mean[j]
    std = propagated(within, jacobians) if spread else np.full((n_tasks, n_a), np.nan)
    return mean, std
