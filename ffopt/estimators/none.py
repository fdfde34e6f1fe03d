"""No estimation: the feedforward keeps ``theta_init`` for the whole run."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorDefaults
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    lane_theta,
    mark_failures,
    next_task,
    plant_and_measure,
    record_theta,
)


@dataclass(frozen=True)
class NoEstimator(EstimatorDefaults):
    mode: ClassVar[str] = "none"
    method: ClassVar[str] = "ls"
    label: ClassVar[str] = "none (fixed feedforward)"
    records: ClassVar[frozenset[str]] = frozenset()
    estimates: ClassVar[bool] = False

    def driver(self):
        return drive_fixed


@nb.njit(cache=True, error_model="numpy")
def drive_fixed(c, d, s, traces, tasks, settings, changes):
    """The loop with a fixed feedforward: stages 1, 2, 4, 5 of Fig. 1 (no estimator)."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    record = traces.theta.shape[0] == n_samples
    theta = lane_theta(c.theta_init, n_lanes)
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
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)
        if record:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
            if n_failed == n_lanes:
                return n_failed
        if k + 1 == task_end:
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed
