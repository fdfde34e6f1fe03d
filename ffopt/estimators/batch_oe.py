"""Batch-to-batch output error: Procedure 1 with the maximum-likelihood estimate of each task
(docs/theory.md §8).

With white measurement noise the task's data are the output-error model ``y_m = B/A(theta) u
+ v``, ``A = sum_i theta_i psi_i``; its least-squares fit in the output,

    theta^{j+1}, d = argmin sum_{k in task j} (y_m(k) - B/A(theta) u(k))^2,

is the maximum-likelihood estimate: consistent in closed loop (the model output depends on
past noise only) and efficient, reaching the Cramer-Rao bound
(:mod:`ffopt.theory.bound`).  The plant's state at the task start ``d`` is estimated with
theta.  Per sample the estimator keeps the task's ``B(q) u`` and ``y_m`` and the IV sums;
after the task, the IV estimate starts Levenberg-Marquardt iterations on the model in
difference form (:func:`ffopt.kernel.output_error.fit_lanes`, twin
:func:`output_error_fit`).  A task whose iterations do not converge keeps the best point
found (no worse than the IV start) and is flagged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from ffopt.estimators.base import EstimatorDefaults, setting
from ffopt.estimators.batch_iv import (
    InstrumentDefaults,
    instrument_settings,
    instrument_sums,
    iv_solve,
    record,  # the IV estimator's traces: regressors and instrument
)
from ffopt.instruments import Instrument, ReferenceRegressor
from ffopt.kernel.driver import instantiate, no_occasional
from ffopt.kernel.layout import FLAG_NOT_CONVERGED
from ffopt.kernel.output_error import fit_lanes, initial_differences, oe_response
from ffopt.kernel.stages import regressors, stage


class OESettings(NamedTuple):
    """The driver's settings: the IV start's instrument, the basis in difference form and the
    task buffers' length."""

    z_det: np.ndarray  # (N, n_a)
    delay: int
    weight: float
    difference_basis: np.ndarray  # (n_a, n + 1), the kernel's coordinates
    rows: int  # n + the longest task
    max_iterations: int


@dataclass(frozen=True)
class BatchOutputError(InstrumentDefaults, EstimatorDefaults):
    """Batch-to-batch output error (Procedure 1 with the maximum-likelihood estimate)."""

    instrument: Instrument = setting(default_factory=ReferenceRegressor,
                                     description="the IV estimate that starts the iterations "
                                     "(default reference)")  # fmt: skip
    max_iterations: int = setting(20, description="Levenberg-Marquardt iterations per task",
                                  ge=1, le=1000)  # fmt: skip

    mode: ClassVar[str] = "batch"
    method: ClassVar[str] = "oe"
    label: ClassVar[str] = "batch-to-batch output error (Procedure 1, maximum likelihood)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar", "instrument"})
    theory: ClassVar[str] = "ffopt.theory.bound:predict_batch_oe"

    @property
    def short_label(self) -> str:
        return "OE"

    def describe(self) -> str:
        return f"batch OE (from IV, {self.instrument.describe()})"

    def driver(self):
        return drive_batch_oe

    def kernel_settings(self, loop) -> OESettings:
        gw = np.ascontiguousarray(loop.feedforward.difference_basis, dtype=float)
        longest = int(np.max(np.diff(loop.reference.task_starts)))
        return OESettings(*instrument_settings(self.instrument, loop), gw,
                          gw.shape[1] - 1 + longest, int(self.max_iterations))  # fmt: skip


def output_error_fit(gw, theta_start, x, y_m, y_past, max_iterations=20):
    """The plain twin of :func:`ffopt.kernel.output_error.fit_lanes` for one record: the same
    Levenberg-Marquardt, written with numpy on :func:`~ffopt.kernel.output_error.oe_response`.
    ``x`` = B(q) u and ``y_m`` over the task, ``y_past`` the n outputs before it.  Returns
    ``(theta, converged)``."""
    from ffopt.kernel import output_error as oe

    n_a, n = gw.shape[0], gw.shape[1] - 1
    params = np.concatenate([np.asarray(theta_start, float),
                             initial_differences(np.asarray(y_past, float), n)])  # fmt: skip
    floor = x.size * (64.0 * np.finfo(float).eps * np.max(np.abs(y_m))) ** 2

    def evaluate(p):
        y, jac = oe_response(oe.alpha_of(gw, p[:n_a]), gw, x, p[n_a:].copy())
        e = y_m - y
        return float(e @ e), jac.T @ jac, jac.T @ e

    sse, jtj, jte = evaluate(params)
    damping = oe.DAMPING_START
    eye = np.eye(n_a + n)
    for _ in range(max_iterations + 1):
        scale = 1.0 / np.sqrt(np.diag(jtj))
        scaled = jtj * np.outer(scale, scale)
        step = scale * np.linalg.solve(scaled + oe.DAMPING_FLOOR * eye, jte * scale)
        if step @ jte <= oe.RELATIVE_DECREASE * sse / x.size + floor:
            return params[:n_a], True
        trial = params + scale * np.linalg.solve(scaled + damping * eye, jte * scale)
        t_sse, t_jtj, t_jte = evaluate(trial)
        if t_sse <= sse:
            stalled = sse - t_sse <= oe.STAGNATION * sse + floor
            params, sse, jtj, jte = trial, t_sse, t_jtj, t_jte
            if stalled:
                return params[:n_a], True
            damping = max(damping * oe.DAMPING_DOWN, oe.DAMPING_FLOOR)
        else:
            damping *= oe.DAMPING_UP
            if damping > oe.DAMPING_GIVE_UP:
                break
    return params[:n_a], False


@stage
def start(n_params, n_lanes, settings):
    """The IV work (``phi``, ``ubar``, ``z``, ``Z^T Phi``, ``Z^T Ubar``), then the task's
    buffers of ``B(q) u`` and ``y_m`` (the n samples before the task first: zero, at rest) and
    the task's sample count."""
    rows = settings.rows
    return (np.zeros((n_params, n_lanes)), np.zeros(n_lanes), np.zeros((n_params, n_lanes)),
            np.zeros((n_params, n_params, n_lanes)), np.zeros((n_params, n_lanes)),
            np.zeros((rows, n_lanes)), np.zeros((rows, n_lanes)),
            np.zeros(1, dtype=np.int64))  # fmt: skip


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """Stage 3: the regressors, the instrument and the IV sums; the sample into the task's
    buffers."""
    phi, ubar, z, cross, rhs, x_task, y_task, count = work
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    instrument_sums(n_lanes, n_taps, k, m, d, s, settings, phi, ubar, z, cross, rhs)
    buffer_sample(n_lanes, settings.difference_basis.shape[1] - 1 + count[0], m & d.mask, s,
                  ubar, x_task, y_task)  # fmt: skip
    count[0] += 1
    return False


@stage
def buffer_sample(n_lanes, row, now, s, ubar, x_buf, y_buf):
    """This sample's ``B(q) u`` and ``y_m`` into row ``row`` of the fit's buffers (T, R)."""
    for r in range(n_lanes):
        x_buf[row, r] = ubar[r]
        y_buf[row, r] = s.y_m[now, r]


@stage
def close(theta, work, flags, task, settings):
    """The IV estimate, then the output-error fit from it; the task's last n outputs become
    the next task's past."""
    x_task, y_task, count = work[5], work[6], work[7]
    iv_solve(theta, work[3], work[4], flags, task)
    gw = settings.difference_basis
    n = gw.shape[1] - 1
    used = count[0]
    converged = np.zeros(theta.shape[1], dtype=np.bool_)
    fit_lanes(gw, theta, x_task, y_task, n, used, settings.max_iterations, converged)
    for r in range(theta.shape[1]):
        if not converged[r]:
            flags[r, task] |= FLAG_NOT_CONVERGED
    for i in range(n):
        for r in range(y_task.shape[1]):  # loops, not slices: see rls._lane_sums
            y_task[i, r] = y_task[used + i, r]
    count[0] = 0


#: Procedure 1 with output error: the loop of Fig. 1, the task kept per sample, a fit after
#: each task.
# e_fb stored at every lane count: its own step hides the store (ffopt.kernel.driver.Driver)
drive_batch_oe = instantiate("drive_batch_oe", globals(), start=start, estimate=estimate,
                             occasional=no_occasional, record=record, close=close,
                             unkept_error=False)  # fmt: skip
