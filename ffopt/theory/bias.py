"""The expected least-squares estimate under measurement noise, in a form that holds.

The paper's eq. (30) cannot be used as printed: it inverts ``[(R_yy + 2 R_yv + R_vv) Gamma_a]``,
an ``n_psi x n_a`` matrix (not square unless n_a = n_psi); ``Gamma_a^T`` is missing on the left;
and ``2 R_yv`` silently assumes ``R_yv`` symmetric, which feedback breaks.  The corrected form
used here (docs/theory.md §3):  With ``phi(k) = G Y_m(k)``, ``G`` the (n_a, L) basis matrix
(``G = Gamma_a^T``), ``Y(k) = [y(k), ..., y(k - L + 1)]^T`` and ``ubar = theta0^T G Y_0``
(exact for the simulated plant, ``A y0 = B u``), the estimate of eq. (20) over a task converges to

    theta_bar = (G M_mm G^T)^-1 G M_m0 G^T theta0,
    M_mm = sum_k E[Y_m(k) Y_m(k)^T],   M_m0 = sum_k E[Y_m(k) Y_0(k)^T]

(a ratio of expectations, exact to first order in 1/N).  During a task the controller is
fixed, so with ``S = 1/(1 + P C_fb)`` and ``T = 1 - S``

    y_m = y_det + S v,        y0 = y_det - T v,

where ``y_det`` is the noise-free response to the reference and the feedforward in use.  Then
``M_mm = sum Y_det Y_det^T + sigma^2 sum C_SS(k)`` and
``M_m0 = sum Y_det Y_det^T - sigma^2 sum C_ST(k)``, with the finite-record covariances

    C_SS(k)[a, b] = sum_{j=0}^{k - max(a,b)} s_j s_{j + |a - b|}
    C_ST(k)[a, b] = [b >= a] s_{b - a} - C_SS(k)[a, b]          (T v = v - S v)

from the impulse response ``s`` of ``S`` over the record (the noise starts at k = 0).

* Noise free (Corollary 1): ``theta_bar = theta0``.
* Open loop (Corollary 2): ``S = 1``, ``C_SS = I``, ``C_ST = 0``: the noise only inflates
  ``M_mm`` and the estimate is attenuated towards zero.
* Closed loop: ``C_ST != 0`` adds the correlation between ``y0`` and ``v`` that feedback creates.

The derivation, and the first-order spread, are in docs/theory.md §3-§4.

For batch mode (Procedure 1) task j is predicted with the feedforward in use during it: the
prediction for task j-1 (``theta_init`` for the first task).  This neglects the correlation
between a task's estimate and the tail of the previous task's noise through ``S``.  Online
(recursive) estimation changes the controller every sample; no prediction applies there.
"""

from __future__ import annotations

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
from ffopt.theory.spread import (
    inherited_share,
    least_squares_covariance,
    propagated,
    sensitivity,
)


def predicted_estimate(
    loop: PreparedLoop,
    variance: float,
    theta_in_use: np.ndarray,
    responses: LoopResponses | None = None,
    tasks: range | None = None,
) -> np.ndarray:
    """theta_bar for ``tasks`` (default all), given the parameter in use in each task.

    ``theta_in_use`` is (n_tasks, n_a).  Returns (n_tasks, n_a), NaN outside ``tasks``.
    Where the basis spans the plant, ``G M_m0 a = G M_m0 G^T theta0`` (the form used since the
    first release, kept so that those predictions stay bit for bit); otherwise ``ubar =
    a(q) y0`` with the plant's own ``a``, and at zero noise the prediction is the noise-free
    least-squares estimate.
    """
    if loop.feedforward.denominator is None:
        raise ValueError("the plant denominator is unknown for this shaper; no bias prediction")
    responses = responses or loop_responses(loop)
    g, a, taps = regression_target(loop)
    tt = loop.feedforward.theta_true
    starts = loop.reference.task_starts
    y_det, _ = deterministic_response(loop, theta_in_use, responses)
    support = responses.s_support
    # filter first (phi_det = G Y_det), then form moments: the quadratic form G (Y Y^T) G^T
    # would cancel ~9 digits for the acceleration basis at 1 ms
    phi_det = lagged(y_det, taps) @ g.T
    ubar_det = np.convolve(y_det, a)[: y_det.size]  # a(q) y_det
    out = np.full(theta_in_use.shape, np.nan)
    for j in tasks if tasks is not None else range(starts.size - 1):
        lo, hi = int(starts[j]), int(starts[j + 1])
        block = phi_det[lo:hi]
        det = block.T @ block
        c_ss, c_st = noise_sums(support, taps, lo, hi)
        m_mm = det + variance * (g @ c_ss @ g.T)  # G M_mm G^T
        if tt is not None:
            m_m0 = det - variance * (g @ c_st @ g.T)  # G M_m0 G^T
            out[j] = np.linalg.solve(m_mm, m_m0 @ tt.theta)
        else:
            rhs = block.T @ ubar_det[lo:hi] - variance * (g @ c_st @ a)  # G M_m0 a
            out[j] = np.linalg.solve(m_mm, rhs)
    return out


def predict_batch_ls(loop: PreparedLoop, variance: float, spread: bool = True) -> BiasPrediction:
    """Procedure 1 with LS: task j estimated with the prediction of task j-1 in use
    (theta_init first); mean by the corrected theorem, spread to first order (§3, §4; NaN
    without ``spread``: a curve of the mean costs a fraction)."""
    n_tasks, n_a = loop.reference.n_tasks, loop.n_params
    tt = loop.feedforward.theta_true
    theta_true = tt.theta if tt is not None else np.full(n_a, np.nan)
    responses = loop_responses(loop)
    in_use = np.empty((n_tasks, n_a))
    predicted = np.empty((n_tasks, n_a))
    current = loop.feedforward.theta_init.astype(float)
    # the prediction of task j depends on the parameter in use during task j only, but that
    # parameter is the previous prediction: solve task by task
    for j in range(n_tasks):
        in_use[j] = current
        predicted[j] = predicted_estimate(loop, variance, in_use, responses, range(j, j + 1))[j]
        current = predicted[j]
    if not spread:
        return BiasPrediction(predicted, np.full(predicted.shape, np.nan), theta_true,
                              mean_expansion=False)  # fmt: skip
    within, shares = least_squares_covariance(loop, variance, in_use, predicted, responses)
    jacobians = np.zeros_like(within)
    for j in range(1, n_tasks):  # the mean's sensitivity to the estimate in use (§4)

        def mean_of(theta, j=j):
            trial = in_use.copy()
            trial[j:] = theta
            return predicted_estimate(loop, variance, trial, responses, range(j, j + 1))[j]

        jacobians[j] = sensitivity(mean_of, in_use[j], predicted[j])
    return BiasPrediction(predicted, propagated(within, jacobians), theta_true,
                          inherited_share(shares, jacobians), mean_expansion=False)  # fmt: skip
