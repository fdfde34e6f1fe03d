"""The compiled per-sample loop (paper Figs. 1-2) in the order of operations of NOTES section 1.

At sample k:

1. ``y0(k)``   plant ``P = B/A``, strictly proper (depends on ``u(k-1), u(k-2), ...``)
2. ``y_m(k) = y0(k) + v(k)``                                              (eq. 25)
3. ``e_fb(k) = r_s(k) - y_m(k)``, ``u_fb(k) = C_fb(q) e_fb(k)``, ``r_s = C_r r``
4. estimator: ``phi(k) = Psi(q) y_m(k)`` (eq. 27), ``ubar(k) = B(q) u(k)`` (eq. 13, past inputs);
   online mode updates theta by RLS (eqs. 21-24); batch mode accumulates ``Phi^T Phi`` and
   ``Phi^T Ubar`` and solves eq. (20) after the task's last sample (Procedure 1)
5. ``u_ff(k) = theta(k)^T Psi(q) r(k)``, ``u(k) = u_fb(k) + u_ff(k)``

``r_s`` and ``Psi(q) r`` do not depend on the loop and are computed before the kernel.
Per-sample traces of theta, diag(P), phi and ubar are written only when their arrays have N
rows; with one row they are overwritten in place (no per-sample storage, as sweeps need).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorCode
from ffopt.estimators.batch_ls import inverse_normal_matrix, solve_normal_equations
from ffopt.estimators.rls import rls_update_inplace

NONE = int(EstimatorCode.NONE)
BATCH_LS = int(EstimatorCode.BATCH_LS)
ONLINE_RLS = int(EstimatorCode.ONLINE_RLS)

#: Kernel status codes.
STATUS_OK = 0
STATUS_NONFINITE = 1
#: Per-task flags.
FLAG_SINGULAR = 1  # batch: Phi^T Phi singular, previous estimate kept
FLAG_WINDOW_OPEN = 2  # online: the initial window has not closed yet at the task's end


@nb.njit(cache=True)
def _fir(coef, x, k):
    """``sum_i coef[i] x[k-i]`` with zero initial conditions."""
    acc = 0.0
    top = min(coef.size - 1, k)
    for i in range(top + 1):
        acc += coef[i] * x[k - i]
    return acc


@nb.njit(cache=True)
def simulate_kernel(
    plant_num, plant_den, fb_num, fb_den, shaper, basis,
    r_shaped, r_basis, noise, task_starts,
    mode, forgetting, covariance_limit, initial_window, theta_init, P0,
    u, u_ff, u_fb, y0, y_m,
    theta_trace, cov_trace, phi_trace, ubar_trace,
    task_theta, task_sse, task_max, task_flags,
):  # fmt: skip
    """Run the loop over all samples; returns ``(status, sample_index)``.

    All polynomials have ``den[0] == 1``; ``plant_num[0] == 0``.  Output arrays are written in
    place.  On a non-finite ``y0`` or ``u`` the loop stops at that sample with
    ``STATUS_NONFINITE``.
    """
    n_samples = r_shaped.size
    n_params = theta_init.size
    n_basis = basis.shape[1]
    record = 1 if theta_trace.shape[0] == n_samples else 0
    theta = theta_init.copy()
    P = P0.copy()
    phi = np.zeros(n_params)
    p_phi = np.zeros(n_params)
    normal = np.zeros((n_params, n_params))  # Phi^T Phi of the current window / task
    rhs = np.zeros(n_params)  # Phi^T Ubar
    window_open = mode == ONLINE_RLS and initial_window > 0
    task = 0
    task_end = task_starts[1]
    sse = 0.0
    emax = 0.0
    for k in range(n_samples):
        # 1. plant output (strictly proper: u[k] is not used)
        acc = 0.0
        for i in range(1, min(plant_num.size - 1, k) + 1):
            acc += plant_num[i] * u[k - i]
        for i in range(1, min(plant_den.size - 1, k) + 1):
            acc -= plant_den[i] * y0[k - i]
        y0[k] = acc
        # 2. measurement, eq. (25)
        y_m[k] = acc + noise[k]
        # 3. feedback on e_fb = r_s - y_m
        acc = 0.0
        for i in range(min(fb_num.size - 1, k) + 1):
            acc += fb_num[i] * (r_shaped[k - i] - y_m[k - i])
        for i in range(1, min(fb_den.size - 1, k) + 1):
            acc -= fb_den[i] * u_fb[k - i]
        u_fb[k] = acc
        # 4. estimator
        if mode != NONE:
            for j in range(n_params):
                acc = 0.0
                for i in range(min(n_basis - 1, k) + 1):
                    acc += basis[j, i] * y_m[k - i]
                phi[j] = acc  # eq. (27)
            ubar = 0.0
            for i in range(1, min(shaper.size - 1, k) + 1):
                ubar += shaper[i] * u[k - i]  # eq. (13), B[0] == 0
            if mode == ONLINE_RLS and not window_open:
                rls_update_inplace(theta, P, phi, ubar, forgetting, covariance_limit, p_phi)
            else:
                for i in range(n_params):
                    rhs[i] += phi[i] * ubar
                    for j in range(n_params):
                        normal[i, j] += phi[i] * phi[j]
                if window_open and k + 1 >= initial_window:
                    if solve_normal_equations(normal, rhs, theta):
                        inverse_normal_matrix(normal, P)  # P(t0) = (Phi(t0)^T Phi(t0))^-1
                        window_open = False
            row = k * record
            for j in range(n_params):
                phi_trace[row, j] = phi[j]
                cov_trace[row, j] = P[j, j]
            ubar_trace[row] = ubar
        # 5. feedforward with the parameter in use at k
        acc = 0.0
        for j in range(n_params):
            acc += theta[j] * r_basis[k, j]
            theta_trace[k * record, j] = theta[j]
        u_ff[k] = acc
        u[k] = u_fb[k] + acc
        if not (math.isfinite(u[k]) and math.isfinite(y0[k])):
            return STATUS_NONFINITE, k
        err = r_shaped[k] - y0[k]
        sse += err * err
        emax = max(emax, abs(err))
        # end of a task: summaries, and the batch update of Procedure 1
        if k + 1 == task_end:
            task_sse[task] = sse
            task_max[task] = emax
            if mode == BATCH_LS:
                if not solve_normal_equations(normal, rhs, theta):
                    task_flags[task] |= FLAG_SINGULAR
                normal[:, :] = 0.0
                rhs[:] = 0.0
            if window_open:
                task_flags[task] |= FLAG_WINDOW_OPEN
            for j in range(n_params):
                task_theta[task, j] = theta[j]
            sse = 0.0
            emax = 0.0
            task += 1
            if task < task_starts.size - 1:
                task_end = task_starts[task + 1]
    return STATUS_OK, n_samples
