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
so that no loop needs a bounds test; R realizations ("lanes") run in lockstep with all state
stored lane-minor, so each stage is a branch-free loop over contiguous lanes that LLVM
vectorises.  Each lane does exactly the arithmetic of a single run (tested bit for bit).
Per-sample traces of theta, diag(P), phi and ubar are written only when their arrays have N
rows (runs); sweeps pass one row and skip them.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorCode
from ffopt.estimators.batch_ls import inverse_normal_matrix, solve_normal_equations

NONE = int(EstimatorCode.NONE)
BATCH_LS = int(EstimatorCode.BATCH_LS)
ONLINE_RLS = int(EstimatorCode.ONLINE_RLS)

#: Per-task flags.
FLAG_SINGULAR = 1  # batch: Phi^T Phi singular, previous estimate kept
FLAG_WINDOW_OPEN = 2  # online: the initial window has not closed yet at the task's end


@nb.njit(cache=True, error_model="numpy")
def simulate_kernel(
    plant_num, plant_den, fb_num, fb_den, shaper, basis, theta_init,
    r_shaped, r_basis, noise, noise_scale, task_starts,
    mode, forgetting, covariance_limit, initial_window, P0,
    history, mask, u, u_ff, u_fb, e_fb, y0, y_m,
    theta_trace, cov_trace, phi_trace, ubar_trace,
    task_theta, task_sse, task_max, task_flags, failed_at,
):  # fmt: skip
    """Run R independent realizations of the loop in lockstep; returns how many diverged.

    Coefficient arguments are tuples (``basis`` a tuple of equal-length tuples, ``theta_init``
    a tuple), with ``den[0] == 1`` and ``plant_num[0] == 0``.  Realizations (lanes) share the
    reference and differ in ``noise`` (N, R): ``y_m = y0 + noise_scale * noise``.  Running
    lanes side by side overlaps their dependency chains, which a single loop cannot.

    Signals ``u, u_ff, u_fb, e_fb, y0, y_m`` are (L, R); sample k of lane r is at
    ``[(history + k) & mask, r]``: full records with ``L = history + N`` and ``mask = -1``, or
    ring buffers with ``L`` a power of two above ``history`` and ``mask = L - 1`` (sweeps).
    The first ``history`` rows are zero (initial rest).  Traces (theta, diag(P), phi: (T, R,
    n_a); ubar: (T, R)) are recorded when ``T = N`` and left untouched otherwise.
    ``failed_at[r]`` gets the first sample with a non-finite ``u`` or ``y0`` (else -1); the run
    stops when every lane has failed.
    """
    n_samples = r_shaped.size
    n_lanes = noise.shape[1]
    n_params = len(theta_init)
    record = theta_trace.shape[0] == n_samples
    # lane-minor state: every loop over lanes reads and writes contiguous memory (SIMD)
    theta = np.empty((n_params, n_lanes))
    P = np.empty((n_params, n_params, n_lanes))
    for i in range(n_params):
        theta[i, :] = theta_init[i]
        for j in range(n_params):
            P[i, j, :] = P0[i, j]
    phi = np.zeros((n_params, n_lanes))
    p_phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    quad = np.zeros(n_lanes)
    resid = np.zeros(n_lanes)
    normal = np.zeros((n_params, n_params, n_lanes))  # Phi^T Phi of the current window / task
    rhs = np.zeros((n_params, n_lanes))  # Phi^T Ubar
    window = mode == ONLINE_RLS and initial_window > 0
    window_open = np.full(n_lanes, window)
    n_open = n_lanes if window else 0
    active = np.full(n_lanes, 0.0 if window else 1.0)  # 1.0 where RLS updates run
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    failed_at[:] = -1
    n_failed = 0
    inv_forgetting = 1.0 / forgetting
    task = 0
    task_end = task_starts[1]
    for k in range(n_samples):
        m = history + k
        now = m & mask
        rs = r_shaped[k]
        # 1. plant output (strictly proper: u(k) is not used); 2. measurement, eq. (25);
        # 3. feedback error e_fb = r_s - y_m
        for r in range(n_lanes):
            acc = 0.0
            for i in range(1, len(plant_num)):
                acc += plant_num[i] * u[(m - i) & mask, r]
            for i in range(1, len(plant_den)):
                acc -= plant_den[i] * y0[(m - i) & mask, r]
            y0[now, r] = acc
            ym = acc + noise_scale * noise[k, r]
            y_m[now, r] = ym
            e_fb[now, r] = rs - ym
        # 3. feedback u_fb = C_fb(q) e_fb
        for r in range(n_lanes):
            acc = 0.0
            for i in range(len(fb_num)):
                acc += fb_num[i] * e_fb[(m - i) & mask, r]
            for i in range(1, len(fb_den)):
                acc -= fb_den[i] * u_fb[(m - i) & mask, r]
            u_fb[now, r] = acc
        # 4. estimator
        if mode != NONE:
            for j in range(n_params):
                row = basis[j]
                for r in range(n_lanes):
                    acc = 0.0
                    for i in range(len(row)):
                        acc += row[i] * y_m[(m - i) & mask, r]
                    phi[j, r] = acc  # eq. (27)
            for r in range(n_lanes):
                acc = 0.0
                for i in range(1, len(shaper)):
                    acc += shaper[i] * u[(m - i) & mask, r]  # eq. (13), B[0] == 0
                ubar[r] = acc
            if mode == ONLINE_RLS:
                # RLS step of ffopt.estimators.rls.rls_update, written out (its docstring),
                # the same arithmetic per lane, lanes side by side.  ``active`` is 1.0, or
                # 0.0 while a lane's initial window is open: x * 1.0 is exact, x * 0.0 leaves
                # theta and P as they are, so no lane needs a branch of its own.
                for i in range(n_params):
                    for r in range(n_lanes):
                        acc = 0.0
                        for j in range(n_params):
                            acc += P[i, j, r] * phi[j, r]
                        p_phi[i, r] = acc  # P phi
                for r in range(n_lanes):
                    q = 0.0
                    pred = 0.0
                    for i in range(n_params):
                        q += phi[i, r] * p_phi[i, r]  # phi' P phi
                        pred += phi[i, r] * theta[i, r]  # phi' theta
                    quad[r] = 1.0 / (forgetting + q) * active[r]  # 1 / (lambda + phi' P phi)
                    resid[r] = ubar[r] - pred
                for i in range(n_params):
                    for r in range(n_lanes):
                        theta[i, r] += p_phi[i, r] * quad[r] * resid[r]  # eq. (21)
                for r in range(n_lanes):
                    trace = 0.0
                    for i in range(n_params):
                        for j in range(n_params):
                            P[i, j, r] -= p_phi[i, r] * p_phi[j, r] * quad[r]  # P - K phi' P
                        trace += P[i, i, r]
                    inflate = active[r] > 0.0 and trace * inv_forgetting <= covariance_limit
                    resid[r] = inv_forgetting if inflate else 1.0
                for i in range(n_params):
                    for j in range(i, n_params):
                        for r in range(n_lanes):
                            value = 0.5 * (P[i, j, r] + P[j, i, r]) * resid[r]  # eq. (23)
                            P[i, j, r] = value
                            P[j, i, r] = value
                if n_open:  # the paper's start: P(t0) = (Phi^T Phi)^-1 from a first window
                    for r in range(n_lanes):
                        if not window_open[r]:
                            continue
                        for i in range(n_params):
                            rhs[i, r] += phi[i, r] * ubar[r]
                            for j in range(n_params):
                                normal[i, j, r] += phi[i, r] * phi[j, r]
                        if k + 1 >= initial_window:
                            lane_theta = theta[:, r].copy()
                            if solve_normal_equations(normal[:, :, r].copy(), rhs[:, r].copy(),
                                                      lane_theta):  # fmt: skip
                                theta[:, r] = lane_theta
                                lane_p = np.empty((n_params, n_params))
                                inverse_normal_matrix(normal[:, :, r].copy(), lane_p)
                                P[:, :, r] = lane_p
                                window_open[r] = False
                                active[r] = 1.0
                                n_open -= 1
            elif mode == BATCH_LS:  # accumulate Phi^T Phi and Phi^T Ubar for eq. (20)
                for i in range(n_params):
                    for r in range(n_lanes):
                        rhs[i, r] += phi[i, r] * ubar[r]
                    for j in range(n_params):
                        for r in range(n_lanes):
                            normal[i, j, r] += phi[i, r] * phi[j, r]
            if record:
                for r in range(n_lanes):
                    for j in range(n_params):
                        phi_trace[k, r, j] = phi[j, r]
                        cov_trace[k, r, j] = P[j, j, r]
                    ubar_trace[k, r] = ubar[r]
        # 5. feedforward with the parameter in use at k, and the positioning error
        bad = 0
        for r in range(n_lanes):
            acc = 0.0
            for j in range(n_params):
                acc += theta[j, r] * r_basis[k, j]
            u_ff[now, r] = acc
            uk = u_fb[now, r] + acc
            u[now, r] = uk
            yk = y0[now, r]
            err = rs - yk
            sse[r] += err * err
            a = abs(err)
            emax[r] = a if a > emax[r] else emax[r]
            bad += 0 if (abs(uk) < np.inf and abs(yk) < np.inf) else 1
        if record:
            for r in range(n_lanes):
                for j in range(n_params):
                    theta_trace[k, r, j] = theta[j, r]
        if bad:  # rare: find the lanes that just failed
            for r in range(n_lanes):
                finite = abs(u[now, r]) < np.inf and abs(y0[now, r]) < np.inf
                if not finite and failed_at[r] < 0:
                    failed_at[r] = k
                    n_failed += 1
            if n_failed == n_lanes:
                return n_failed
        # end of a task: summaries, and the batch update of Procedure 1
        if k + 1 == task_end:
            for r in range(n_lanes):
                task_sse[r, task] = sse[r]
                task_max[r, task] = emax[r]
                if mode == BATCH_LS:
                    lane_theta = theta[:, r].copy()
                    if solve_normal_equations(normal[:, :, r].copy(), rhs[:, r].copy(),
                                              lane_theta):  # fmt: skip
                        theta[:, r] = lane_theta
                    else:
                        task_flags[r, task] |= FLAG_SINGULAR
                    normal[:, :, r] = 0.0
                    rhs[:, r] = 0.0
                if window_open[r]:
                    task_flags[r, task] |= FLAG_WINDOW_OPEN
                for j in range(n_params):
                    task_theta[r, task, j] = theta[j, r]
                sse[r] = 0.0
                emax[r] = 0.0
            task += 1
            if task < task_starts.size - 1:
                task_end = task_starts[task + 1]
    return n_failed
