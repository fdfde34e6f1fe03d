"""Batch-to-batch instrumental variables: Procedure 1 with ``theta^{j+1} = (Z^T Phi)^-1 Z^T
Ubar`` from task j's data (docs/theory.md §4).

Consistent where least squares is biased by the noise: the instrument ``z`` is correlated with
the regressor but not with the equation error.  Per sample the estimator accumulates ``Z^T
Phi`` and ``Z^T Ubar`` (:func:`iv_accumulate`, twin :func:`accumulate_iv`); the solve runs
once per task, and a singular or badly conditioned ``Z^T Phi`` keeps the previous estimate
and flags the task.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numba as nb
import numpy as np

from ffopt.instruments import Instrument, ReferenceRegressor
from ffopt.kernel.layout import FLAG_SINGULAR
from ffopt.kernel.linalg import solve_general
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    instrument,
    lane_theta,
    mark_failures,
    next_task,
    plant_and_measure,
    record_instrument,
    record_regressors,
    record_theta,
    regressors,
    stage,
)


class IVSettings(NamedTuple):
    """The instrument in the kernel's form: ``z(k) = z_det[k] + weight * phi(k - delay)``."""

    z_det: np.ndarray  # (N, n_a)
    delay: int
    weight: float  # 1.0 with a delayed part, 0.0 without


def instrument_settings(instr: Instrument, loop) -> tuple[np.ndarray, int, float]:
    """``(z_det, delay, weight)`` from :class:`ffopt.instruments.KernelInstrument`."""
    kernel = instr.for_kernel(loop.r_shaped, loop.feedforward.basis)
    delay, weight = (kernel.delay, 1.0) if kernel.delay >= 0 else (0, 0.0)
    return kernel.deterministic, delay, weight


class InstrumentDefaults:
    """What every IV estimator takes from its instrument: its problems (under
    ``estimator.instrument``) and how far back it reads the measured output."""

    instrument: Instrument

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return [(("instrument", *p), m) for p, m in self.instrument.problems(basis_length)]

    def signal_history(self, n_taps: int) -> int:
        return n_taps + self.instrument.lookback


@dataclass(frozen=True)
class BatchInstrumentalVariables(InstrumentDefaults):
    instrument: Instrument = field(default_factory=ReferenceRegressor)

    mode: ClassVar[str] = "batch"
    method: ClassVar[str] = "iv"
    label: ClassVar[str] = "batch-to-batch instrumental variables (Procedure 1 with IV)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar", "instrument"})
    estimates: ClassVar[bool] = True

    def driver(self):
        return drive_batch_iv

    def kernel_settings(self, loop) -> IVSettings:
        return IVSettings(*instrument_settings(self.instrument, loop))


def instrumental_variables(z: np.ndarray, phi: np.ndarray, ubar: np.ndarray) -> np.ndarray:
    """``(Z^T Phi)^-1 Z^T Ubar`` by a plain dense solve (``z``, ``phi``: (N, n_a))."""
    return np.linalg.solve(z.T @ phi, z.T @ ubar)


def accumulate_iv(
    cross: np.ndarray, rhs: np.ndarray, z: np.ndarray, phi: np.ndarray, ubar: float
) -> tuple[np.ndarray, np.ndarray]:
    """One sample into ``Z^T Phi`` and ``Z^T Ubar`` (state in, state out): the plain twin of
    :func:`iv_accumulate`, same arithmetic."""
    return cross + np.outer(z, phi), rhs + z * ubar


@stage
def iv_accumulate(n_lanes, cross, rhs, z, phi, ubar):
    """``Z^T Phi += z phi^T``, ``Z^T Ubar += z ubar`` for every lane ((n_a, n_a, R), (n_a, R))."""
    n_params = phi.shape[0]
    for i in range(n_params):
        for r in range(n_lanes):
            rhs[i, r] += z[i, r] * ubar[r]
        for j in range(n_params):
            for r in range(n_lanes):
                cross[i, j, r] += z[i, r] * phi[j, r]


@stage
def iv_solve(theta, cross, rhs, flags, task):
    """The IV estimate for every lane after its task; singular lanes keep theta and are
    flagged.  Resets the sums for the next task."""
    for r in range(theta.shape[1]):
        estimate = theta[:, r].copy()
        if solve_general(cross[:, :, r].copy(), rhs[:, r].copy(), estimate):
            theta[:, r] = estimate
        else:
            flags[r, task] |= FLAG_SINGULAR
        cross[:, :, r] = 0.0
        rhs[:, r] = 0.0


@nb.njit(cache=True, error_model="numpy")
def drive_batch_iv(c, d, s, traces, tasks, settings, changes):
    """Procedure 1 with IV: the loop of Fig. 1, IV sums per sample, a solve after each task."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    n_taps = len(c.basis[0])
    record = traces.theta.shape[0] == n_samples
    theta = lane_theta(c.theta_init, n_lanes)
    phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    z = np.zeros((n_params, n_lanes))
    cross = np.zeros((n_params, n_params, n_lanes))  # Z^T Phi of the current task
    rhs = np.zeros((n_params, n_lanes))  # Z^T Ubar
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    tasks.failed_at[:] = -1
    n_failed = 0
    task = 0
    task_end = d.task_starts[1]
    for k in range(n_samples):
        m = d.history + k
        now = m & d.mask
        plant_and_measure(n_lanes, c, d, s, k, m, now, changes)
        feedback(n_lanes, c, s, m, now, d.mask)
        regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s.y_m, s.u, m, d.mask, phi,
                   ubar)  # fmt: skip
        instrument(n_lanes, n_taps, k, settings.z_det, settings.delay, settings.weight,
                   d.basis, s.y_m, m, d.mask, z)  # fmt: skip
        iv_accumulate(n_lanes, cross, rhs, z, phi, ubar)
        if record:
            record_regressors(n_params, n_lanes, traces, k, phi, ubar)
            record_instrument(n_params, n_lanes, traces, k, z)
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)
        if record:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
            if n_failed == n_lanes:
                return n_failed
        if k + 1 == task_end:
            iv_solve(theta, cross, rhs, tasks.flags, task)
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed
