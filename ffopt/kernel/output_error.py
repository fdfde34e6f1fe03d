"""The output-error model ``A(theta)(q) y = B(q) u`` in difference form, compiled: its
simulation, its sensitivities and the Gauss-Newton (Levenberg-Marquardt) fit of a task
(docs/theory.md §8).

``A(q) = sum_i theta_i psi_i(q)`` is written in powers of ``w = 1 - q^-1``: ``A = sum_j
alpha_j w^j`` with ``alpha = G_w^T theta`` (``G_w``: the basis in difference form,
:func:`ffopt.feedforward.basis.difference_matrix`).  The state is the output's differences
``d_j(k - 1) = w^j y(k - 1)``, ``j < n``; with ``tail_j = sum_{i=j}^{n-1} d_i(k - 1)``

    g(k)   = (x(k) - sum_j alpha_j tail_j) / sum_j alpha_j        (= w^n y(k))
    d_j(k) = g(k) + tail_j                                          (y(k) = d_0(k))

for the input ``x = B(q) u`` (:func:`oe_step`).  Every state is an increment, never a
difference of two large numbers: at 50 kHz the q^-1 recursion ``y(k) = 4 y(k-1) - 6 y(k-2)
...`` of a snap basis loses 13 digits, this form none.  Integrators of ``1/A`` (the mass:
``alpha = (0, 0, m / Ts^2)``) are the recursion's own ``d_j`` and need nothing special: over
one task the predictor runs from an estimated initial state ``d_j(start - 1)``, so a
marginally stable (or unstable) ``1/A`` is simulated exactly as far as the task goes.

The sensitivities follow from differentiating ``A y = x``: ``A (dy/dtheta_i) = -psi_i(q) y``
(zero initial state) and ``A (dy/dd_m) = 0`` from the unit state ``e_m``; both run through
the same step.  :func:`oe_response` is the single-record reference (the theory's Jacobian,
the tests' twin); :func:`fit_lanes` fits every lane of a task at once, lanes innermost.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ffopt.kernel.linalg import inverse_normal_matrix, solve_normal_equations

_inline = nb.njit(cache=True, error_model="numpy", inline="always")
_compiled = nb.njit(cache=True, error_model="numpy")

#: Levenberg-Marquardt: the damping's start, its factors, and the level at which a lane whose
#: steps keep failing stops (its last accepted point stands).
DAMPING_START = 1e-6
DAMPING_DOWN = 0.1
DAMPING_UP = 10.0
DAMPING_GIVE_UP = 1e8
#: A lane has converged when the Gauss-Newton step predicts a decrease of the sum of squares
#: below this share of it per sample (or below the rounding floor of the task's outputs).
#: The decrease is ``dtheta' J'J dtheta``; with ``sigma^2 ~ SSE / N`` the remaining step is
#: then below 1e-3 of the estimate's own standard deviation (``(dtheta / sd)^2 = gain N /
#: SSE``), far below anything a Monte Carlo can see.
RELATIVE_DECREASE = 1e-6
#: ... or when an accepted step lowered the sum of squares by less than this share of it.
STAGNATION = 1e-12
#: The least damping (relative to the diagonal of ``J^T J``), also in the convergence test's
#: step: an over-parameterised model (a basis richer than the plant) has initial-state
#: directions the data cannot tell apart.
DAMPING_FLOOR = 1e-10


@_inline
def oe_step(alpha, alpha_sum, state, x):
    """One sample of ``A(w) y = x`` in place: ``state`` holds ``d_j(k - 1)`` and leaves with
    ``d_j(k)``; returns ``g(k) = w^n y(k)`` (module docstring)."""
    n = state.size
    acc = x
    tail = 0.0
    for j in range(n - 1, -1, -1):
        tail += state[j]
        acc -= alpha[j] * tail
        state[j] = tail
    g = acc / alpha_sum
    for j in range(n):
        state[j] += g
    return g


@_inline
def basis_of_output(gw, i, state, g):
    """``psi_i(q) y(k) = sum_j G_w[i, j] w^j y(k)`` from the differences at sample k."""
    n = state.size
    acc = gw[i, n] * g
    for j in range(n):
        acc += gw[i, j] * state[j]
    return acc


def alpha_of(gw: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``alpha = G_w^T theta``: A's coefficients in powers of w."""
    return np.asarray(gw, float).T @ np.asarray(theta, float)


@_compiled
def oe_response(alpha, gw, x, x0):
    """The model output ``y`` (N,) and its Jacobian ``J = dy / d(theta, d(-1))`` (N, n_a + n)
    over one record driven by ``x = B(q) u`` from the initial differences ``x0`` (n,)."""
    n = alpha.size - 1
    n_a = gw.shape[0]
    n_samples = x.size
    alpha_sum = 0.0
    for j in range(n + 1):
        alpha_sum += alpha[j]
    states = np.zeros((1 + n_a + n, n))
    for j in range(n):  # loops, not slice assignments (rls._lane_sums says why)
        states[0, j] = x0[j]
    for m in range(n):
        states[1 + n_a + m, m] = 1.0
    y = np.empty(n_samples)
    jac = np.empty((n_samples, n_a + n))
    for k in range(n_samples):
        g = oe_step(alpha, alpha_sum, states[0], x[k])
        y[k] = states[0, 0] if n > 0 else g
        for i in range(n_a):
            drive = -basis_of_output(gw, i, states[0], g)
            gi = oe_step(alpha, alpha_sum, states[1 + i], drive)
            jac[k, i] = states[1 + i, 0] if n > 0 else gi
        for m in range(n):
            oe_step(alpha, alpha_sum, states[1 + n_a + m], 0.0)
            jac[k, n_a + m] = states[1 + n_a + m, 0]
    return y, jac


@_compiled
def initial_differences(past, n):
    """``d_j(-1) = w^j y(-1)``, ``j < n``, from ``past`` = ``y(-n) .. y(-1)`` (oldest first)."""
    out = np.empty(n)
    row = past[::-1].copy()  # row[i] = y(-1 - i)
    for j in range(n):
        out[j] = row[0]
        for i in range(n - 1 - j):  # one more backward difference
            row[i] = row[i] - row[i + 1]
    return out


@_compiled
def _pass(gw, params, x, y_m, n_hist, count, jtj, jte, sse):
    """Sum of squares, ``J^T J`` and ``J^T e`` of every lane at ``params`` (n_p, R) over the
    task's ``count`` samples (rows ``n_hist ..`` of ``x`` and ``y_m``, (T, R)); returns the
    filters' states after the last sample, (1 + n_p, n, R): the model's ``d`` and its
    derivatives with respect to each parameter."""
    n_a = gw.shape[0]
    n = gw.shape[1] - 1
    n_p = n_a + n
    n_lanes = params.shape[1]
    alpha = np.zeros((n + 1, n_lanes))
    alpha_sum = np.zeros(n_lanes)
    for j in range(n + 1):
        for i in range(n_a):
            for r in range(n_lanes):
                alpha[j, r] += gw[i, j] * params[i, r]
        for r in range(n_lanes):
            alpha_sum[r] += alpha[j, r]
    states = np.zeros((1 + n_p, n, n_lanes))
    for m in range(n):
        for r in range(n_lanes):
            states[0, m, r] = params[n_a + m, r]
            states[1 + n_a + m, m, r] = 1.0
    inv_sum = 1.0 / alpha_sum  # one division per lane, not per filter and sample
    g = np.empty((1 + n_p, n_lanes))
    tail = np.empty(n_lanes)
    out = np.empty((1 + n_p, n_lanes))  # each filter's output y(k) (its d_0(k), or g for n = 0)
    e = np.empty(n_lanes)
    jtj[:] = 0.0
    jte[:] = 0.0
    sse[:] = 0.0
    for k in range(n_hist, n_hist + count):
        for r in range(n_lanes):
            g[0, r] = x[k, r]
        for f in range(1 + n_p):
            if f >= 1 + n_a:  # the free responses
                for r in range(n_lanes):
                    g[f, r] = 0.0
            # oe_step, lanes innermost: tails from the top, then the new differences
            for r in range(n_lanes):
                tail[r] = 0.0
            for j in range(n - 1, -1, -1):
                for r in range(n_lanes):
                    tail[r] += states[f, j, r]
                    g[f, r] -= alpha[j, r] * tail[r]
                    states[f, j, r] = tail[r]
            for r in range(n_lanes):
                g[f, r] *= inv_sum[r]
            for j in range(n):
                for r in range(n_lanes):
                    states[f, j, r] += g[f, r]
            if n > 0:
                for r in range(n_lanes):
                    out[f, r] = states[f, 0, r]
            else:
                for r in range(n_lanes):
                    out[f, r] = g[f, r]
            if f == 0:  # the theta sensitivities' drives: -psi_i(q) y(k)
                for i in range(n_a):
                    for r in range(n_lanes):
                        g[1 + i, r] = -gw[i, n] * g[0, r]
                    for j in range(n):
                        for r in range(n_lanes):
                            g[1 + i, r] -= gw[i, j] * states[0, j, r]
        for r in range(n_lanes):
            e[r] = y_m[k, r] - out[0, r]
            sse[r] += e[r] * e[r]
        for p in range(n_p):
            for r in range(n_lanes):
                jte[p, r] += out[1 + p, r] * e[r]
            for q in range(p, n_p):
                for r in range(n_lanes):
                    jtj[p, q, r] += out[1 + p, r] * out[1 + q, r]
    for p in range(n_p):
        for q in range(p):
            for r in range(n_lanes):
                jtj[p, q, r] = jtj[q, p, r]
    return states


@_compiled
def fit_lanes(gw, theta, x, y_m, n_hist, count, max_iterations, converged):
    """The output-error estimate of every lane from one task, in place of ``theta`` (n_a, R):
    Levenberg-Marquardt on ``(theta, d(start - 1))`` from ``theta`` (the IV estimate) and the
    measured output's differences before the task.  ``x``, ``y_m`` (T, R) hold the task's
    ``B(q) u`` and ``y_m`` from row ``n_hist`` (= n) on, the ``n`` samples of ``y_m`` before
    it above.  ``converged[r]`` says whether lane r met the convergence test; a lane that did
    not keeps its best point (no worse than the start).  Returns ``(params, jtj)``: the fitted
    ``(theta, d(start - 1))`` (n_p, R) and ``J^T J`` there (n_p, n_p, R)."""
    n_a = gw.shape[0]
    n = gw.shape[1] - 1
    n_p = n_a + n
    n_lanes = theta.shape[1]
    params = np.empty((n_p, n_lanes))
    floor = np.zeros(n_lanes)
    for r in range(n_lanes):
        for i in range(n_a):
            params[i, r] = theta[i, r]
        if n > 0:
            first = initial_differences(y_m[:n_hist, r].copy(), n)
            for j in range(n):
                params[n_a + j, r] = first[j]
        big = 0.0
        for k in range(n_hist, n_hist + count):
            big = max(big, abs(y_m[k, r]))
        floor[r] = count * (64.0 * 2.220446049250313e-16 * big) ** 2  # rounding of y itself
    jtj = np.empty((n_p, n_p, n_lanes))
    jte = np.empty((n_p, n_lanes))
    sse = np.empty(n_lanes)
    _pass(gw, params, x, y_m, n_hist, count, jtj, jte, sse)
    trial = params.copy()
    t_jtj = np.empty_like(jtj)
    t_jte = np.empty_like(jte)
    t_sse = np.empty(n_lanes)
    damping = np.full(n_lanes, DAMPING_START)
    done = np.zeros(n_lanes, dtype=np.bool_)
    converged[:] = False
    damped = np.empty((n_p, n_p))
    step = np.empty(n_p)
    iterations = 0
    for _ in range(max_iterations + 1):
        active = 0
        for r in range(n_lanes):
            for p in range(n_p):
                trial[p, r] = params[p, r]
            if done[r]:
                continue
            # Gauss-Newton step: is there anything left to gain?  (A floor of damping keeps
            # initial-state directions the task cannot tell apart from making it singular.)
            normal = jtj[:, :, r]
            for p in range(n_p):
                for q in range(n_p):
                    damped[p, q] = normal[p, q]
                damped[p, p] += DAMPING_FLOOR * normal[p, p]
            if not solve_normal_equations(damped, jte[:, r].copy(), step):
                done[r] = True  # some parameter not excited at all: the best point stands
                continue
            gain = 0.0
            for p in range(n_p):
                gain += step[p] * jte[p, r]
            if gain <= RELATIVE_DECREASE * sse[r] / count + floor[r]:
                done[r] = True
                converged[r] = True
                continue
            for p in range(n_p):
                for q in range(n_p):
                    damped[p, q] = normal[p, q]
                damped[p, p] += damping[r] * normal[p, p]
            if not solve_normal_equations(damped, jte[:, r].copy(), step):
                done[r] = True
                continue
            for p in range(n_p):
                trial[p, r] = params[p, r] + step[p]
            active += 1
        if active == 0 or iterations == max_iterations:
            break
        iterations += 1
        _pass(gw, trial, x, y_m, n_hist, count, t_jtj, t_jte, t_sse)
        for r in range(n_lanes):
            if done[r]:
                continue
            if t_sse[r] <= sse[r]:  # accepted: less damping
                if sse[r] - t_sse[r] <= STAGNATION * sse[r] + floor[r]:
                    done[r] = True  # no progress left but rounding's
                    converged[r] = True
                for p in range(n_p):
                    params[p, r] = trial[p, r]
                    jte[p, r] = t_jte[p, r]
                    for q in range(n_p):
                        jtj[p, q, r] = t_jtj[p, q, r]
                sse[r] = t_sse[r]
                damping[r] = max(damping[r] * DAMPING_DOWN, DAMPING_FLOOR)
            else:  # rejected (or not finite): more damping
                damping[r] *= DAMPING_UP
                if damping[r] > DAMPING_GIVE_UP:
                    done[r] = True
    for r in range(n_lanes):
        for i in range(n_a):
            theta[i, r] = params[i, r]
    return params, jtj


@_compiled
def window_end(gw, params, x, y_m, n_hist, count, state, P):
    """From a fit of the first ``count`` samples (``params`` of :func:`fit_lanes`): the model's
    state after them ``d(count - 1)`` into ``state`` (n, R) and the covariance of ``(theta,
    d(count - 1))`` into ``P`` (n_p, n_p, R), ``T (J^T J)^-1 T^T`` with ``T`` the Jacobian of
    ``(theta, d(start - 1)) -> (theta, d(count - 1))`` (the sensitivities' final states).
    Returns False for lanes whose ``J^T J`` is singular (``ok`` as an array)."""
    n_a = gw.shape[0]
    n = gw.shape[1] - 1
    n_p = n_a + n
    n_lanes = params.shape[1]
    jtj = np.empty((n_p, n_p, n_lanes))
    jte = np.empty((n_p, n_lanes))
    sse = np.empty(n_lanes)
    states = _pass(gw, params, x, y_m, n_hist, count, jtj, jte, sse)
    ok = np.zeros(n_lanes, dtype=np.bool_)
    inverse = np.empty((n_p, n_p))
    jac = np.zeros((n_p, n_p))
    product = np.empty((n_p, n_p))
    for r in range(n_lanes):
        normal = jtj[:, :, r].copy()
        for p in range(n_p):
            normal[p, p] += DAMPING_FLOOR * normal[p, p]
        if not inverse_normal_matrix(normal, inverse):
            continue
        for i in range(n_a):
            jac[i, :] = 0.0
            jac[i, i] = 1.0
        for j in range(n):
            state[j, r] = states[0, j, r]
            for q in range(n_p):
                jac[n_a + j, q] = states[1 + q, j, r]
        # P = (jac inverse) jac^T by loops: no BLAS and no slice assignment in the kernel
        for i in range(n_p):
            for q in range(n_p):
                acc = 0.0
                for p in range(n_p):
                    acc += jac[i, p] * inverse[p, q]
                product[i, q] = acc
        for i in range(n_p):
            for j in range(n_p):
                acc = 0.0
                for q in range(n_p):
                    acc += product[i, q] * jac[j, q]
                P[i, j, r] = acc
        ok[r] = True
    return ok
