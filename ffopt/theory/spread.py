"""The spread of the batch estimates, and the IV prediction (docs/theory.md §4).

Linearised around its mean, a task's estimate deviates by ``M^-1 (f - E f)`` with
``f_i = sum_{k in task} x_i(k) y(k)``: the regressor or instrument ``x_i`` against the
residual ``y = Ubar - Phi theta_bar``.  Both are a deterministic part plus filtered noise,
``x_i = x_i,det + h_xi v`` and ``y = y_det + h_y v``, so (Gaussian v)

    Cov(f) = sigma^2 W W^T + sigma^4 Q,
    W_i(n) = corr(x_i,det, h_y)(n) + corr(y_det, h_xi)(n)          (first order)
    Q_ij   = sum_tau (N_task - |tau|) [R_xixj R_yy + R_xiy R_yxj](tau)  (second order)

with ``R_ab(tau) = sum_m h_a(m) h_b(m + tau)`` (the loop's noise taken as stationary over the
task: exact but for the start of the record, where the loop starts at rest).  For least
squares the second-order term dominates: the regressor's own noise (``6 sigma^2 / Ts^4`` for
the acceleration basis) against the residual's.  For IV with the reference instrument
``x = z`` is deterministic and only the first-order term remains; the delayed instrument
carries noise and has both.

* IV: ``M = Z^T Phi_det``, ``y = -a(q) v`` (``a(q) = theta0^T Psi(q)``), ``h_xi`` the delayed
  ``psi_i S`` for the delayed instrument.
* LS around ``theta_bar``: ``M = G M_mm G^T`` (as in the mean), ``x_i = phi_i`` with
  ``h_xi = psi_i S``, ``y_det = (a - abar)(q) y_det``, ``h_y = -a + (a - abar) S``.

After the first task the feedforward in use is itself a random estimate: task j's estimate
inherits ``J_j Cov(theta_{j-1}) J_j^T`` with ``J_j = d theta_bar_j / d theta_in_use``, the
mean's sensitivity to the parameter in use (central differences of the mean), so

    Cov(theta_j) = J_j Cov(theta_{j-1}) J_j^T + Cov_task(theta_j)          (:func:`propagated`)

(the correlation between the previous estimate and this task's noise, through the tail of S
across the task boundary, is neglected).  ``J_j = 0`` where the mean is theta0 whatever is in
use (IV with a spanning basis); least squares and a basis that does not span the plant have
``J_j != 0``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ffopt.simulation.experiment import PreparedLoop
from ffopt.theory.responses import (
    BiasPrediction,
    LoopResponses,
    deterministic_response,
    lagged,
    loop_responses,
    noise_sums,
    regression_target,
)


def _fftconvolve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.signal import fftconvolve  # lazily: keeps scipy.signal off the run path

    return fftconvolve(a, b)


def correlation(x: np.ndarray, h: np.ndarray, start: int, stop: int) -> np.ndarray:
    """``w(n) = sum_{k=start}^{stop-1} x(k) h(k - n)`` for ``n = 0 .. stop - 1`` (``h`` causal,
    its samples beyond its length zero)."""
    seg = x[start:stop][::-1]  # seg[p] = x(stop - 1 - p)
    conv = _fftconvolve(seg, h[:stop])  # conv(q) = sum_m x(stop - 1 - q + m) h(m)
    w = np.zeros(stop)
    # w(n) = conv(stop - 1 - n); conv has length (stop - start) + len(h) - 1
    idx = stop - 1 - np.arange(stop)
    ok = idx < conv.size
    w[ok] = conv[idx[ok]]
    return w


def _lag_products(ha: np.ndarray, hb: np.ndarray, span: int) -> np.ndarray:
    """``R_ab(tau)`` for ``tau = -(span - 1) .. span - 1``."""
    c = _fftconvolve(ha[::-1], hb)  # c(q) = R_ab(q - (len(ha) - 1))
    out = np.zeros(2 * span - 1)
    for t in range(-(span - 1), span):
        q = t + ha.size - 1
        if 0 <= q < c.size:
            out[t + span - 1] = c[q]
    return out


def _second_order(hx: list[np.ndarray], hy: np.ndarray, span: int) -> np.ndarray:
    """``Q`` of the module docstring for a task of ``span`` samples."""
    n_a = len(hx)
    weight = span - np.abs(np.arange(-(span - 1), span))
    r_yy = _lag_products(hy, hy, span)
    r_xy = [_lag_products(h, hy, span) for h in hx]  # R_{x_i y}(tau)
    Q = np.empty((n_a, n_a))
    for i in range(n_a):
        for j in range(i, n_a):
            r_xx = _lag_products(hx[i], hx[j], span)
            r_yx = r_xy[j][::-1]  # R_{y x_j}(tau) = R_{x_j y}(-tau)
            Q[i, j] = Q[j, i] = np.sum(weight * (r_xx * r_yy + r_xy[i] * r_yx))
    return Q


def _covariance(variance, M, x_det, hx, y_det, hy, lo, hi) -> np.ndarray:
    """``M^-1 Cov(f) M^-T`` for one task (module docstring), (n_a, n_a)."""
    n_a = M.shape[0]
    W = np.stack([correlation(x_det[:, i], hy, lo, hi) + correlation(y_det, hx[i], lo, hi)
                  for i in range(n_a)])  # fmt: skip
    cov = variance * (W @ W.T) + variance**2 * _second_order(hx, hy, hi - lo)
    left = np.linalg.solve(M, cov)
    out = np.linalg.solve(M, left.T)
    return (out + out.T) / 2


def sensitivity(mean_of: Callable[[np.ndarray], np.ndarray], in_use: np.ndarray,
                mean: np.ndarray) -> np.ndarray:  # fmt: skip
    """``J = d mean / d in_use`` (n_a, n_a) by central differences of ``mean_of(in_use)``: a
    relative step of 1e-4 (of the larger of the parameter in use and the mean) keeps the
    truncation (step^2) and the rounding of the mean (1e-12 / step) near 1e-8."""
    n_a = in_use.size
    out = np.empty((n_a, n_a))
    for i in range(n_a):
        size = max(abs(in_use[i]), abs(mean[i]))
        h = 1e-4 * (size if size > 0 else 1.0)
        up, down = in_use.astype(float).copy(), in_use.astype(float).copy()
        up[i] += h
        down[i] -= h
        out[:, i] = (mean_of(up) - mean_of(down)) / (2 * h)
    return out


def propagated(within: np.ndarray, sensitivities: np.ndarray) -> np.ndarray:
    """Standard deviations (n_tasks, n_a) from each task's own covariance ``within`` (n_tasks,
    n_a, n_a) and ``J_j`` (n_tasks, n_a, n_a; the first task's is not used: theta_init is
    fixed): ``Cov_j = J_j Cov_{j-1} J_j^T + within_j`` (module docstring)."""
    cov = within[0]
    out = np.empty(within.shape[:2])
    out[0] = np.sqrt(np.diag(cov))
    for j in range(1, within.shape[0]):
        jac = sensitivities[j]
        cov = jac @ cov @ jac.T + within[j]
        out[j] = np.sqrt(np.diag(cov))
    return out


def least_squares_covariance(
    loop: PreparedLoop,
    variance: float,
    in_use: np.ndarray,
    theta_bar: np.ndarray,
    responses: LoopResponses,
) -> np.ndarray:
    """Each task's own covariance of its batch LS estimate (the parameter in use fixed), (n_tasks,
    n_a, n_a)."""
    g, a, taps = regression_target(loop)  # ubar = a(q) y0, a = G^T theta0 where that exists
    n_a = g.shape[0]
    y_det, s = deterministic_response(loop, in_use, responses)
    phi_det = lagged(y_det, taps) @ g.T
    starts = loop.reference.task_starts
    n = loop.n_samples
    out = np.empty((*in_use.shape, n_a))
    hx = [_fftconvolve(g[i], s)[:n] for i in range(n_a)]  # psi_i S
    for j in range(starts.size - 1):
        lo, hi = int(starts[j]), int(starts[j + 1])
        block = phi_det[lo:hi]
        c_ss, _ = noise_sums(s, taps, lo, hi)
        M = block.T @ block + variance * (g @ c_ss @ g.T)  # G M_mm G^T
        delta = a - g.T @ theta_bar[j]  # a - abar
        hy = _fftconvolve(delta, s)[:n]
        hy[:taps] -= a
        r_det = np.convolve(y_det, delta)[:n]
        out[j] = _covariance(variance, M, phi_det, hx, r_det, hy, lo, hi)
    return out


def predict_batch_iv(loop: PreparedLoop, variance: float, spread: bool = True) -> BiasPrediction:
    """Procedure 1 with IV, task by task with the previous task's mean in use (theta_init
    first): the mean is theta0 for a valid instrument where the basis spans the plant, else
    the noise-free IV estimate ``(Z^T Phi_det)^-1 Z^T a(q) y_det``; and the spread with the
    inherited term (NaN without ``spread``)."""
    g, a, taps = regression_target(loop)
    n_a = g.shape[0]
    n = loop.n_samples
    tt = loop.feedforward.theta_true
    n_tasks = loop.reference.n_tasks
    responses = loop_responses(loop)
    kernel = loop.experiment.estimator.instrument.for_kernel(loop.r_shaped,
                                                             loop.feedforward.basis)  # fmt: skip
    starts = loop.reference.task_starts
    mean = np.empty((n_tasks, n_a))
    within = np.full((n_tasks, n_a, n_a), np.nan)
    jacobians = np.zeros((n_tasks, n_a, n_a))
    in_use = np.empty((n_tasks, n_a))

    def task_of(j, in_use):
        """Task j's IV matrix, instrument, noise-free output and mean with ``in_use``."""
        y_det, s = deterministic_response(loop, in_use, responses)
        phi_det = lagged(y_det, taps) @ g.T
        z = kernel.deterministic.copy()
        if kernel.delay >= 0:  # z = Psi y_m(k - d): delayed phi_det plus delayed psi_i S v
            z[kernel.delay :] += phi_det[: n - kernel.delay]
        lo, hi = int(starts[j]), int(starts[j + 1])
        M = z[lo:hi].T @ phi_det[lo:hi]  # Z^T Phi_det
        if tt is not None:
            theta = tt.theta
        else:
            theta = np.linalg.solve(M, z[lo:hi].T @ np.convolve(y_det, a)[lo:hi])
        return M, z, y_det, s, theta

    current = loop.feedforward.theta_init.astype(float)
    for j in range(n_tasks):
        in_use[j:] = current  # tasks after j do not affect task j (causal), but keep them finite
        M, z, y_det, s, mean[j] = task_of(j, in_use)
        current = mean[j]
        if not spread:
            continue
        if tt is None and j > 0:  # the mean follows the parameter in use

            def mean_of(theta, j=j):
                trial = in_use.copy()
                trial[j:] = theta
                return task_of(j, trial)[4]

            jacobians[j] = sensitivity(mean_of, in_use[j], mean[j])
        hx = [np.zeros(1) for _ in range(n_a)]
        if kernel.delay >= 0:
            d = kernel.delay
            hx = [np.concatenate([np.zeros(d), _fftconvolve(g[i], s)[: n - d]])
                  for i in range(n_a)]  # fmt: skip
        # residual at the mean: (a - abar)(q) y_det - a(q) v + (a - abar)(q) S v
        delta = a - g.T @ mean[j]
        hy = _fftconvolve(delta, s)[:n]
        hy[:taps] -= a
        r_det = np.convolve(y_det, delta)[:n]
        lo, hi = int(starts[j]), int(starts[j + 1])
        within[j] = _covariance(variance, M, z, hx, r_det, hy, lo, hi)
    std = propagated(within, jacobians) if spread else np.full((n_tasks, n_a), np.nan)
    return BiasPrediction(mean, std, tt.theta if tt is not None else np.full(n_a, np.nan))
