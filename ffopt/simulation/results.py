"""Results of one run as small objects with named fields."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.simulation.experiment import PreparedLoop


@dataclass(frozen=True)
class TaskSummary:
    """Per-task results, arrays over tasks.

    ``theta`` (n_tasks, n_a): online, theta at the task's last sample; batch, the least-squares
    estimate from that task's data (used during the next task).  ``flags``: bit 1, batch
    ``Phi^T Phi`` singular (previous estimate kept); bit 2, online initial window still open.
    """

    theta: np.ndarray
    rms_error: np.ndarray
    max_error: np.ndarray
    flags: np.ndarray


@dataclass(frozen=True)
class RunResult:
    """Every signal of a run (names as in docs/theory.md), with its prepared loop.

    ``failed_at`` is the sample index of the first non-finite value, or None.
    """

    loop: PreparedLoop
    t: np.ndarray
    r: np.ndarray
    r_shaped: np.ndarray
    u: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    y0: np.ndarray
    y_m: np.ndarray
    v: np.ndarray
    theta: np.ndarray  # (N, n_a), parameter in use at each sample
    task_index: np.ndarray  # (N,) the task each sample belongs to (0-based)
    tasks: TaskSummary  # per-task summaries
    failed_at: int | None
    # per-sample estimator traces, None where the estimator does not produce them
    phi: np.ndarray | None = None  # (N, n_a) regressor, eq. (27)
    ubar: np.ndarray | None = None  # (N,) B(q) u, eq. (13)
    covariance_diagonal: np.ndarray | None = None  # (N, n_a) diag P (recursive estimators)
    instrument: np.ndarray | None = None  # (N, n_a) the instrument z (IV estimators)
    #: (n_tasks, n_a): the per-task estimates of the same experiment without noise, where no
    #: theta0 exists (the basis does not span the plant): the reference for the bias
    theta_noise_free: np.ndarray | None = None

    @property
    def error(self) -> np.ndarray:
        """Positioning error ``r_s - y0`` (paper eq. 3, Fig. 5)."""
        return self.r_shaped - self.y0
