"""The stages of the loop at sample k, in the order of Fig. 1 (conventions in docs/theory.md).

1. ``plant_and_measure``  ``y0(k)`` from the plant's state (strictly proper), ``y_m = y0 + v``
   (eq. 25), feedback error ``e_fb = r_s - y_m``, after ``move_controller`` has moved the
   controller's state on (:mod:`ffopt.kernel.plant`: their forms, a fixed plant or one whose
   coefficients switch at given samples, bound into each driver)
2. :func:`feedback`           ``u_fb = C_fb(q) e_fb``
3. :func:`regressors`         ``phi = Psi(q) y_m`` (eq. 27), ``ubar = B(q) u`` (eq. 13, past
   inputs only); then the estimator's own step (``ffopt/estimators/``)
4. :func:`feedforward_and_error`  ``u_ff = theta^T Psi(q) r``, ``u = u_fb + u_ff``; the
   positioning error ``r_s - y0`` (eq. 3) accumulated for the task summary
5. :func:`close_task`         per-task summaries after the task's last sample

Every driver ends a task with :func:`next_task` (summaries and the task bookkeeping they all
share).

Each stage is ``inline="always"``: the driver that calls it compiles to one loop, with no
call overhead.  What the benchmarks (``benchmarks/bench_kernel.py``) taught about splitting:
indexing a tuple of tuples by a loop variable copies the tuple every sample (so the basis
reaches :func:`regressors` as an array), and the parameter count passed into the RLS step
as a compile-time constant made LLVM's code slower, not faster (71 against 30 ns/sample at
one lane), so the estimator steps take it from their arrays.  Folding stage 4 with its
bookkeeping (theta recorded, failures marked) into one stage that takes the ``traces`` and
``tasks`` records as arguments made every driver 9x slower at one lane (16 -> 144 ns/sample,
whatever the estimator): the records' arrays are then reference-counted every sample, where
the drivers touch them only inside rare branches; so the drivers keep those few lines.

Lanes are the inner loop of every stage (lane-minor state: SIMD across realizations); each
lane does exactly the arithmetic of a single run.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ffopt.kernel.plant import feedback_error

stage = nb.njit(cache=True, error_model="numpy", inline="always")


@stage
def feedback(n_lanes, c, d, s, k, now, keep_error):
    """Stage 2: ``u_fb = C_fb(q) e_fb``: ``u_fb(k) = c_c x_c(k) + d_c e_fb(k)``.  The
    controller's state ``x_c(k)`` was moved on with ``e_fb(k-1)`` at the start of the sample
    (``move_controller``, :mod:`ffopt.kernel.plant`): writing it here, after the plant's, left
    the estimators' arrays reference-counted every sample (RLS 215 against 54 ns at one lane)."""
    out = c.feedback_output
    direct = c.feedback_direct
    rs = d.r_shaped[k]
    for r in range(n_lanes):
        acc = direct * feedback_error(s, now, r, rs, keep_error)
        for i in range(len(out)):
            acc += out[i] * s.feedback_state[i, r]
        s.u_fb[now, r] = acc


@stage
def regressors(n_lanes, n_params, n_taps, basis, shaper, s, m, mask, phi, ubar):
    """Stage 3: ``phi = Psi(q) y_m`` (eq. 27) into ``phi`` (n_a, R), ``ubar = B(q) u`` (eq. 13).

    ``basis`` is the (n_a, n_taps) array of :class:`~ffopt.kernel.layout.Drive`, with
    ``n_params`` and ``n_taps`` compile-time constants (tuple lengths): indexing the tuple of
    tuples by a loop variable instead copies the tuple every sample, which doubled the time of
    RLS at one lane and four parameters.  ``y_m`` and ``u`` are read as fields of ``s``:
    passed as arrays, they were reference-counted every sample once the stages before grew
    (the controller's state update: RLS 215 against 54 ns per sample at one lane).
    """
    for j in range(n_params):
        for r in range(n_lanes):
            acc = 0.0
            for i in range(n_taps):
                acc += basis[j, i] * s.y_m[(m - i) & mask, r]
            phi[j, r] = acc
    for r in range(n_lanes):
        acc = 0.0
        for i in range(1, len(shaper)):  # B[0] == 0: past inputs only
            acc += shaper[i] * s.u[(m - i) & mask, r]
        ubar[r] = acc


@stage
def feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax):
    """Stage 4: ``u_ff = theta(k)^T Psi(q) r``, ``u = u_fb + u_ff``, error ``r_s - y0`` (eq. 3).

    Returns the number of lanes whose ``u`` or ``y0`` is not finite at this sample.

    The peak is ``max(emax, |e|) + 0.0``: the same number (``emax`` starts at +0.0 and
    ``|e|`` is never -0.0, so adding +0.0 changes nothing), but a value LLVM cannot see is
    the loaded one, so it stores it plainly.  ``emax[r] = a if a > emax[r] else emax[r]``
    (or ``max`` alone) became a masked store (``vmaskmovpd``), which AMD's cores execute
    slowly: 15 % of the RLS driver's samples under ``perf`` at 64 lanes, the largest single
    cost in it.
    """
    rs = d.r_shaped[k]
    bad = 0
    for r in range(n_lanes):
        acc = 0.0
        for j in range(n_params):
            acc += theta[j, r] * d.r_basis[k, j]
        s.u_ff[now, r] = acc
        uk = s.u_fb[now, r] + acc
        s.u[now, r] = uk
        yk = s.y0[now, r]
        err = rs - yk
        sse[r] += err * err
        a = abs(err)
        emax[r] = max(emax[r], a) + 0.0  # a plain store, not a masked one (docstring)
        bad += 0 if (abs(uk) < np.inf and abs(yk) < np.inf) else 1
    return bad


@stage
def mark_failures(n_lanes, s, now, k, failed_at, n_failed):
    """Record ``k`` for lanes that just turned non-finite; returns the new failure count."""
    for r in range(n_lanes):
        finite = abs(s.u[now, r]) < np.inf and abs(s.y0[now, r]) < np.inf
        if not finite and failed_at[r] < 0:
            failed_at[r] = k
            n_failed += 1
    return n_failed


@stage
def record_theta(n_params, n_lanes, traces, k, theta):
    for r in range(n_lanes):
        for j in range(n_params):
            traces.theta[k, r, j] = theta[j, r]


@stage
def record_regressors(n_params, n_lanes, traces, k, phi, ubar):
    for r in range(n_lanes):
        for j in range(n_params):
            traces.phi[k, r, j] = phi[j, r]
        traces.ubar[k, r] = ubar[r]


@stage
def record_covariance(n_params, n_lanes, traces, k, P):
    for r in range(n_lanes):
        for j in range(n_params):
            traces.covariance_diagonal[k, r, j] = P[j, j, r]


@stage
def record_instrument(n_params, n_lanes, traces, k, z):
    for r in range(n_lanes):
        for j in range(n_params):
            traces.instrument[k, r, j] = z[j, r]


@stage
def close_task(n_params, n_lanes, tasks, task, theta, sse, emax):
    """Stage 5: the task's summaries (estimate, sum of squared errors, peak), then reset."""
    for r in range(n_lanes):
        tasks.sse[r, task] = sse[r]
        tasks.max_error[r, task] = emax[r]
        for j in range(n_params):
            tasks.theta[r, task, j] = theta[j, r]
        sse[r] = 0.0
        emax[r] = 0.0


@stage
def next_task(n_params, n_lanes, tasks, task, theta, sse, emax, task_starts, task_end):
    """Stage 5 after a task's last sample (and the estimator's end-of-task work): the task's
    summaries (:func:`close_task`); returns the next task and its last sample + 1."""
    close_task(n_params, n_lanes, tasks, task, theta, sse, emax)
    task += 1
    if task < task_starts.size - 1:
        task_end = task_starts[task + 1]
    return task, task_end


@stage
def lane_theta(theta_init, n_lanes):
    """``theta`` (n_a, R) with every lane at ``theta_init``."""
    # np.zeros, as the estimators' state is made: one np.empty signature fewer to compile
    theta = np.zeros((len(theta_init), n_lanes))
    for i in range(len(theta_init)):
        theta[i, :] = theta_init[i]
    return theta


@stage
def instrument(n_lanes, n_taps, k, z_det, delay, weight, basis, y_m, m, mask, z):
    """``z(k) = z_det[k] + weight * (Psi(q) y_m)(k - delay)`` into ``z`` (n_a, R)
    (docs/theory.md §4).

    The delayed regressor is read from the measured output's own buffer (its history covers
    ``delay + n_taps`` samples, zero before the record: the loop starts at rest).
    Instruments without a delayed part pass ``weight = 0.0`` (``x * 0.0`` adds a zero: z is
    ``z_det`` exactly): branch-free and with no extra store, since either, even a branch
    never taken, made LLVM's code for the whole RIV loop four times slower at one lane (and
    the parameter count passed in as a constant, twice as slow at four parameters).
    """
    n_params = z.shape[0]
    for j in range(n_params):
        for r in range(n_lanes):
            acc = 0.0
            for i in range(n_taps):
                acc += basis[j, i] * y_m[(m - delay - i) & mask, r]
            z[j, r] = z_det[k, j] + weight * acc
