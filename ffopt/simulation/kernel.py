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

Speed (a rule of the project: no per-sample Python): coefficients arrive as tuples, so numba
compiles one specialisation per combination of orders with every filter loop of fixed length
(unrolled); the signals that feed back (u, u_fb, e_fb, y0, y_m) carry ``history`` leading zeros
so that no loop needs a bounds test.  Per-sample traces of theta, diag(P), phi and ubar are
written only when their arrays have N rows; with one row they are overwritten in place (sweeps).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorCode
from ffopt.estimators.batch_ls import inverse_normal_matrix, solve_normal_equations

NONE = int(EstimatorCode.NONE)
BATCH_LS = int(EstimatorCode.BATCH_LS)
ONLINE_RLS = int(EstimatorCode.ONLINE_RLS)

#: Kernel status codes.
STATUS_OK = 0
STATUS_NONFINITE = 1
#: Per-task flags.
FLAG_SINGULAR = 1  # batch: Phi^T Phi singular, previous estimate kept
FLAG_WINDOW_OPEN = 2  # online: the initial window has not closed yet at the task's end


@nb.njit(cache=True, error_model="numpy")
def simulate_kernel(
    plant_num, plant_den, fb_num, fb_den, shaper, basis,
    r_shaped, r_basis, noise, noise_scale, task_starts,
    mode, forgetting, covariance_limit, initial_window, theta_init, P0,
    history, u, u_ff, u_fb, e_fb, y0, y_m,
    theta_trace, cov_trace, phi_trace, ubar_trace,
    task_theta, task_sse, task_max, task_flags,
):  # fmt: skip
    """Run the loop over all samples; returns ``(status, sample_index)``.

    Coefficient arguments are tuples (``basis`` a tuple of equal-length tuples), with
    ``den[0] == 1`` and ``plant_num[0] == 0``.  ``u, u_fb, e_fb, y0, y_m`` have
    ``history + N`` entries, the first ``history`` zero (at least the longest filter order);
    sample k is at index ``history + k``.  ``y_m = y0 + noise_scale * noise``.  Outputs are
    written in place.  On a non-finite ``y0`` or ``u`` the loop stops with ``STATUS_NONFINITE``.
    """
    n_samples = r_shaped.size
    n_params = theta_init.size
    record = 1 if theta_trace.shape[0] == n_samples else 0
    theta = theta_init.copy()
    P = P0.copy()
    phi = np.zeros(n_params)
    p_phi = np.zeros(n_params)
    normal = np.zeros((n_params, n_params))  # Phi^T Phi of the current window / task
    rhs = np.zeros(n_params)  # Phi^T Ubar
    window_open = mode == ONLINE_RLS and initial_window > 0
    inv_forgetting = 1.0 / forgetting
    task = 0
    task_end = task_starts[1]
    sse = 0.0
    emax = 0.0
    h = history
    for k in range(n_samples):
        m = h + k
        # 1. plant output (strictly proper: u(k) is not used)
        acc = 0.0
        for i in range(1, len(plant_num)):
            acc += plant_num[i] * u[m - i]
        for i in range(1, len(plant_den)):
            acc -= plant_den[i] * y0[m - i]
        y0[m] = acc
        # 2. measurement, eq. (25)
        ym = acc + noise_scale * noise[k]
        y_m[m] = ym
        # 3. feedback on e_fb = r_s - y_m
        e_fb[m] = r_shaped[k] - ym
        acc = 0.0
        for i in range(len(fb_num)):
            acc += fb_num[i] * e_fb[m - i]
        for i in range(1, len(fb_den)):
            acc -= fb_den[i] * u_fb[m - i]
        ufb = acc
        u_fb[m] = ufb
        # 4. estimator
        if mode != NONE:
            for j in range(n_params):
                row = basis[j]
                acc = 0.0
                for i in range(len(row)):
                    acc += row[i] * y_m[m - i]
                phi[j] = acc  # eq. (27)
            ubar = 0.0
            for i in range(1, len(shaper)):
                ubar += shaper[i] * u[m - i]  # eq. (13), B[0] == 0
            if mode == ONLINE_RLS and not window_open:
                # RLS step of ffopt.estimators.rls.rls_update, written out (see its docstring)
                denom = forgetting
                residual = ubar
                for i in range(n_params):
                    acc = 0.0
                    for j in range(n_params):
                        acc += P[i, j] * phi[j]
                    p_phi[i] = acc  # P phi
                    denom += phi[i] * acc  # lambda + phi' P phi
                    residual -= phi[i] * theta[i]  # ubar - phi' theta
                inv_denom = 1.0 / denom
                for i in range(n_params):
                    theta[i] += p_phi[i] * inv_denom * residual  # eq. (21), K = P phi / denom
                trace = 0.0
                for i in range(n_params):
                    for j in range(n_params):
                        P[i, j] -= p_phi[i] * p_phi[j] * inv_denom  # P - K phi' P
                    trace += P[i, i]
                scale = inv_forgetting if trace * inv_forgetting <= covariance_limit else 1.0
                for i in range(n_params):
                    for j in range(i, n_params):
                        value = 0.5 * (P[i, j] + P[j, i]) * scale  # eq. (23), symmetrised
                        P[i, j] = value
                        P[j, i] = value
            else:
                for i in range(n_params):
                    rhs[i] += phi[i] * ubar
                    for j in range(n_params):
                        normal[i, j] += phi[i] * phi[j]
                if window_open and k + 1 >= initial_window:
                    if solve_normal_equations(normal, rhs, theta):
                        inverse_normal_matrix(normal, P)  # P(t0) = (Phi(t0)^T Phi(t0))^-1
                        window_open = False
            row_index = k * record
            for j in range(n_params):
                phi_trace[row_index, j] = phi[j]
                cov_trace[row_index, j] = P[j, j]
            ubar_trace[row_index] = ubar
        # 5. feedforward with the parameter in use at k
        acc = 0.0
        for j in range(n_params):
            acc += theta[j] * r_basis[k, j]
            theta_trace[k * record, j] = theta[j]
        u_ff[k] = acc
        uk = ufb + acc
        u[m] = uk
        if not (math.isfinite(uk) and math.isfinite(y0[m])):
            return STATUS_NONFINITE, k
        err = r_shaped[k] - y0[m]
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
