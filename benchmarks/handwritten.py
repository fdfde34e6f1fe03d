"""A hand-written compiled loop for the paper's case only: the yardstick for the kernel.

Everything fixed at compile time (mass plant of order 2, second-order controller, one
acceleration basis function, online RLS with lambda = 1), all state in local scalars.  It does
the same work as :func:`ffopt.estimators.rls.drive_rls` in online mode without traces:
the closed loop, phi, ubar, the RLS update and the per-task error and parameter summaries.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, error_model="numpy")
def paper_online_loop(pn, pd, cn, cd, sh, psi, r_shaped, r_basis, noise, task_starts, p0):
    b1, b2 = pn[1], pn[2]
    a1, a2 = pd[1], pd[2]
    c0, c1, c2 = cn[0], cn[1], cn[2]
    d1, d2 = cd[1], cd[2]
    s1, s2 = sh[1], sh[2]
    g0, g1, g2 = psi[0], psi[1], psi[2]
    u1 = u2 = 0.0  # u(k-1), u(k-2)
    y1 = y2 = 0.0  # y0(k-1), y0(k-2)
    m1 = m2 = 0.0  # y_m(k-1), y_m(k-2)
    e1 = e2 = 0.0  # e_fb(k-1), e_fb(k-2)
    f1 = f2 = 0.0  # u_fb(k-1), u_fb(k-2)
    theta = 0.0
    P = p0
    n_tasks = task_starts.size - 1
    task_theta = np.empty(n_tasks)
    task_sse = np.empty(n_tasks)
    task_max = np.empty(n_tasks)
    task = 0
    end = task_starts[1]
    sse = 0.0
    emax = 0.0
    for k in range(r_shaped.size):
        y = b1 * u1 + b2 * u2 - a1 * y1 - a2 * y2
        ym = y + noise[k]
        e = r_shaped[k] - ym
        ufb = c0 * e + c1 * e1 + c2 * e2 - d1 * f1 - d2 * f2
        phi = g0 * ym + g1 * m1 + g2 * m2
        ubar = s1 * u1 + s2 * u2
        pphi = P * phi
        inv = 1.0 / (1.0 + phi * pphi)
        theta += pphi * inv * (ubar - phi * theta)
        P -= pphi * pphi * inv
        u = ufb + theta * r_basis[k]
        err = r_shaped[k] - y
        sse += err * err
        emax = max(emax, abs(err))
        if k + 1 == end:
            task_theta[task] = theta
            task_sse[task] = sse
            task_max[task] = emax
            sse = 0.0
            emax = 0.0
            task += 1
            if task < n_tasks:
                end = task_starts[task + 1]
        u2, u1 = u1, u
        y2, y1 = y1, y
        m2, m1 = m1, ym
        e2, e1 = e1, e
        f2, f1 = f1, ufb
    return task_theta, task_sse, task_max
