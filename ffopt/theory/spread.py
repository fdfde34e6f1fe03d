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
    q = np.arange(-(span - 1), span) + ha.size - 1
    inside = (q >= 0) & (q < c.size)
    out[inside] = c[q[inside]]
    return out


def _fourth_moment(ha, hb, hc, hd, span: int) -> float:
    """``Cov(sum_k (a v)(k) (b v)(k), sum_k (c v)(k) (d v)(k))`` per sigma^4 over ``span``
    samples of stationary Gaussian v: ``sum_tau (span - |tau|) [R_ac R_bd + R_ad R_bc](tau)``."""
    weight = span - np.abs(np.arange(-(span - 1), span))
    return float(
        np.sum(
            weight
            * (
                _lag_products(ha, hc, span) * _lag_products(hb, hd, span)
                + _lag_products(ha, hd, span) * _lag_products(hb, hc, span)
            )
        )
    )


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


def _covariance(variance, M, x_det, hx, y_det, hy, lo, hi, W=None) -> np.ndarray:
    """``M^-1 Cov(f) M^-T`` for one task (module docstring), (n_a, n_a); ``W`` the
    :func:`residual_weights` where they are known."""
    if W is None:
        W = residual_weights(x_det, hx, y_det, hy, lo, hi)
    cov = variance * (W @ W.T) + variance**2 * _second_order(hx, hy, hi - lo)
    left = np.linalg.solve(M, cov)
    out = np.linalg.solve(M, left.T)
    return (out + out.T) / 2


def matrix_weights(x_det: np.ndarray, hx: list[np.ndarray], y_det: np.ndarray,
                   hy: list[np.ndarray], lo: int, hi: int) -> np.ndarray:  # fmt: skip
    """The first-order noise of the task's matrix ``M = X^T Y``: ``N = sum_n W(n) v(n)`` with
    ``W_ij(n) = corr(x_i,det, h_yj)(n) + corr(y_j,det, h_xi)(n)``, (hi, n_a, n_a) (``x = y =
    phi`` for LS, ``x = z`` and ``y = phi`` for IV)."""
    n_a = x_det.shape[1]
    w = np.empty((hi, n_a, n_a))
    for i in range(n_a):
        for j in range(n_a):
            w[:, i, j] = (correlation(x_det[:, i], hy[j], lo, hi)
                          + correlation(y_det[:, j], hx[i], lo, hi))  # fmt: skip
    return w


def residual_weights(x_det, hx, y_det, hy, lo, hi) -> np.ndarray:
    """The first-order noise of ``f = X^T (Ubar - Phi theta_bar)``: ``f = sum_n w(n) v(n)``,
    (n_a, hi) (the module docstring's W)."""
    return np.stack([correlation(x_det[:, i], hy, lo, hi) + correlation(y_det, hx[i], lo, hi)
                     for i in range(x_det.shape[1])])  # fmt: skip


def second_order_bias(variance: float, M: np.ndarray, w_matrix: np.ndarray,
                      w_f: np.ndarray) -> np.ndarray:  # fmt: skip
    """``E[-M^-1 N M^-1 f] = -sigma^2 M^-1 sum_n W(n) M^-1 w(n)``: the mean's second-order term
    from the matrix's noise meeting the right-hand side's (a ratio of random quantities).  The
    delayed instrument's is +0.7 % at 3e-12 on the paper case, far beyond its spread."""
    a = np.linalg.solve(M, w_f)  # (n_a, hi): M^-1 w(n)
    return -variance * np.linalg.solve(M, np.einsum("nij,jn->i", w_matrix, a))


def product_moments(hx: list[np.ndarray], h_phi: list[np.ndarray], hy: np.ndarray,
                    span: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The instrument's noise times the regressor's, ``N2_ij = sum_k (h_xi v)(k) (h_phij
    v)(k)``, per sigma^4: ``Var(N2_ij)`` (n_a, n_a) and ``Cov(N2_ij, f2_k)`` (n_a, n_a, n_a)
    with ``f2_k = sum_k (h_xk v)(h_y v)`` (the right-hand side's product; docs/theory.md §4).
    Zero for a deterministic instrument; for the delayed one the matrix's largest noise (the
    paper case at 1e-11: 20 % of ``Z^T Phi``)."""
    n_a = len(hx)
    var = np.empty((n_a, n_a))
    cov = np.empty((n_a, n_a, n_a))
    for i in range(n_a):
        for j in range(n_a):
            var[i, j] = _fourth_moment(hx[i], h_phi[j], hx[i], h_phi[j], span)
            for k in range(n_a):
                cov[i, j, k] = _fourth_moment(hx[i], h_phi[j], hx[k], hy, span)
    return var, cov


def product_bias(variance: float, M: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The mean's second-order term from the matrix's product noise meeting the right-hand
    side's: ``-M^-1 E[N2 M^-1 f2] = -sigma^4 M^-1 sum_jk (M^-1)_jk Cov(N2_ij, f2_k)`` (for the
    delayed instrument: about ``theta Var(N2) / M^2``, +1 % at 3e-12 on the paper case)."""
    m_inv = np.linalg.inv(M)
    return -(variance**2) * (m_inv @ np.einsum("ijk,jk->i", cov, m_inv))


def noise_share(
    variance: float,
    M: np.ndarray,
    w_matrix: np.ndarray,
    cov: np.ndarray,
    product_var: np.ndarray | None = None,
) -> float:
    """How far the first-order theory can be trusted: the size of the estimate's second-order
    deviation against its first-order one, per parameter, at worst.

    The theory expands ``(M_det + N)^-1`` to first order; the next term is ``-M_det^-1 N
    delta_1`` with ``delta_1`` the first-order deviation (covariance ``cov``) and ``N = sum_n
    W(n) v(n)`` (:func:`matrix_weights`).  Taking the two as independent, ``Cov_2 = sigma^2
    sum_n A(n) cov A(n)^T`` with ``A = M_det^-1 W``, plus, for a noisy instrument, each entry's
    product noise ``Var(N2_ij)`` (:func:`product_moments`) acting on ``delta_1,j``; the share
    is ``max_i sqrt(Cov_2,ii / cov_ii)``: near 0 the theory holds, above about 0.1
    (:data:`ffopt.schema.THEORY_SHARE_LIMIT`) it does not.  Invariant to the units of each
    basis function."""
    try:
        a = np.linalg.solve(M, w_matrix)  # (hi, n_a, n_a): M^-1 W(n)
        m_inv = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        return np.inf
    second = variance * np.einsum("nij,jk,nlk->il", a, cov, a)
    if product_var is not None:  # each entry's product noise, taken as independent
        second = second + variance**2 * np.einsum("ki,ij,j,li->kl", m_inv, product_var,
                                                  np.diag(cov), m_inv)  # fmt: skip
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.diag(second) / np.diag(cov)
    return float(np.sqrt(np.max(ratio))) if np.all(np.isfinite(ratio)) else np.inf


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


def inherited_share(shares: np.ndarray, sensitivities: np.ndarray) -> np.ndarray:
    """Each task's :func:`noise_share`, or the previous task's where that is larger and the
    mean follows the parameter in use (``J_j != 0``): a task linearised around a previous
    estimate the theory cannot describe is not described either."""
    out = shares.copy()
    for j in range(1, out.size):
        if np.any(sensitivities[j] != 0):
            out[j] = max(out[j], out[j - 1])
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
    n_a, n_a), and each task's :func:`noise_share` (n_tasks,)."""
    g, a, taps = regression_target(loop)  # ubar = a(q) y0, a = G^T theta0 where that exists
    n_a = g.shape[0]
    y_det, _ = deterministic_response(loop, in_use, responses)
    s = responses.s_support  # S settles: the filters below are as long as it takes, not n
    phi_det = lagged(y_det, taps) @ g.T
    starts = loop.reference.task_starts
    n = loop.n_samples
    out = np.empty((*in_use.shape, n_a))
    shares = np.empty(in_use.shape[0])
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
        weights = matrix_weights(phi_det, hx, phi_det, hx, lo, hi)
        shares[j] = noise_share(variance, block.T @ block, weights, out[j])
    return out, shares


def delayed_moments(h_z: list[np.ndarray], h_phi: list[np.ndarray], h_u: np.ndarray, lo: int,
                    hi: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The delayed instrument's second-order moments over a task, per unit noise variance:
    ``E[Z_v^T Phi_v]`` and ``E[Z_v^T Ubar_v]`` (the noise parts), with ``h_z`` = ``psi_i S``
    delayed by ``d``, ``h_phi`` = ``psi_j S`` and ``h_u = a (S - 1)`` (``ubar_v = a(q) y0_v``;
    docs/theory.md §4).  Uncorrelated only where ``S = 1`` beyond lag d; in closed loop ``S``
    has a tail, and the IV mean moves by ``O(sigma^2)`` (the ratio of expectations, as for
    LS).  Exact for the finite record: sample k holds the terms ``m <= k``."""
    n = h_u.size
    count = np.maximum(0, hi - np.maximum(lo, np.arange(n)))  # samples k in the task with k >= m
    n_a = len(h_phi)
    shift = np.array([[np.sum(h_z[i] * h_phi[j] * count) for j in range(n_a)]
                      for i in range(n_a)])  # fmt: skip
    rhs = np.array([np.sum(h_z[i] * h_u * count) for i in range(n_a)])
    return shift, rhs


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
    shares = np.full(n_tasks, np.nan)
    jacobians = np.zeros((n_tasks, n_a, n_a))
    in_use = np.empty((n_tasks, n_a))
    # the noise's filters, the same in every task: psi_i S, the instrument's (psi_i S delayed
    # for the delayed instrument, none for a deterministic one) and ubar's, a (S - 1)
    s = responses.s_support  # S settles: the filters are as long as it takes, not n
    d = max(kernel.delay, 0)
    length = min(n, s.size + taps + d)  # every filter below, zero beyond

    def filtered(b: np.ndarray, x: np.ndarray) -> np.ndarray:
        out = np.zeros(length)
        y = _fftconvolve(b, x)[:length]
        out[: y.size] = y
        return out

    h_phi = [filtered(g[i], s) for i in range(n_a)]
    hx = [np.zeros(1) for _ in range(n_a)]
    if kernel.delay >= 0:
        hx = [np.concatenate([np.zeros(d), h[: length - d]]) for h in h_phi]
        unit = np.zeros(s.size)
        unit[0] = 1.0
        h_u = filtered(a, s - unit)

    def task_of(j, in_use):
        """Task j's IV matrix, instrument, noise-free output and regressor, and mean with
        ``in_use``."""
        y_det, _ = deterministic_response(loop, in_use, responses)
        phi_det = lagged(y_det, taps) @ g.T
        z = kernel.deterministic.copy()
        if kernel.delay >= 0:  # z = Psi y_m(k - d): delayed phi_det plus delayed psi_i S v
            z[kernel.delay :] += phi_det[: n - kernel.delay]
        lo, hi = int(starts[j]), int(starts[j + 1])
        M = z[lo:hi].T @ phi_det[lo:hi]  # Z^T Phi_det
        if kernel.delay >= 0:  # the instrument's noise meets the regressor's and ubar's
            shift, rhs_shift = delayed_moments(hx, h_phi, h_u, lo, hi)
            rhs = z[lo:hi].T @ np.convolve(y_det, a)[lo:hi]
            theta = np.linalg.solve(M + variance * shift, rhs + variance * rhs_shift)
        elif tt is not None:
            theta = tt.theta
        else:
            theta = np.linalg.solve(M, z[lo:hi].T @ np.convolve(y_det, a)[lo:hi])
        return M, z, y_det, phi_det, theta

    current = loop.feedforward.theta_init.astype(float)
    for j in range(n_tasks):
        in_use[j:] = current  # tasks after j do not affect task j (causal), but keep them finite
        M, z, y_det, phi_det, first = task_of(j, in_use)
        lo, hi = int(starts[j]), int(starts[j + 1])
        # residual at the mean: (a - abar)(q) y_det - a(q) v + (a - abar)(q) S v
        delta = a - g.T @ first
        hy = filtered(delta, s)
        hy[:taps] -= a
        r_det = np.convolve(y_det, delta)[:n]
        w_f = residual_weights(z, hx, r_det, hy, lo, hi)
        weights = matrix_weights(z, hx, phi_det, h_phi, lo, hi)
        mean[j] = first + second_order_bias(variance, M, weights, w_f)
        product_var = None
        if kernel.delay >= 0:  # the instrument's noise times the regressor's
            product_var, product_cov = product_moments(hx, h_phi, hy, hi - lo)
            mean[j] += product_bias(variance, M, product_cov)
        current = mean[j]
        if not spread:
            continue
        if (tt is None or kernel.delay >= 0) and j > 0:  # the mean follows what is in use

            def mean_of(theta, j=j):
                trial = in_use.copy()
                trial[j:] = theta
                return task_of(j, trial)[4]

            jacobians[j] = sensitivity(mean_of, in_use[j], mean[j])
        within[j] = _covariance(variance, M, z, hx, r_det, hy, lo, hi, w_f)
        shares[j] = noise_share(variance, M, weights, within[j], product_var)
    std = propagated(within, jacobians) if spread else np.full((n_tasks, n_a), np.nan)
    return BiasPrediction(
        mean,
        std,
        tt.theta if tt is not None else np.full(n_a, np.nan),
        inherited_share(shares, jacobians),
    )
