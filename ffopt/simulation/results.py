"""Results of one run as small objects with named fields (datasets as the result schema,
:mod:`ffopt.schema`, names them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.schema import SIGNALS
from ffopt.simulation.experiment import PreparedLoop

_SIGNAL_NAMES = frozenset(d.name for d in SIGNALS)


@dataclass(frozen=True)
class TaskSummary:
    """Per-task results, arrays over tasks (``/tasks`` of :mod:`ffopt.schema`).

    ``theta`` (n_tasks, n_a): online, theta at the task's last sample; batch, the least-squares
    estimate from that task's data (used during the next task).  ``flags``: bit 1, batch
    ``Phi^T Phi`` singular (previous estimate kept); bit 2, online initial window still open;
    bit 3, output-error iterations not converged (the schema's ``/tasks/flags``).
    """

    theta: np.ndarray
    rms_error: np.ndarray
    max_error: np.ndarray
    flags: np.ndarray
    #: condition number of each task's normal or IV matrix (ffopt.simulation.conditioning)
    condition: np.ndarray | None = None
    #: Cramer-Rao bound of each task's estimate (n_tasks, n_a), with the run's estimates in use
    #: (ffopt.theory.bound.run_bound); None where it was not computed or does not apply
    crb_std: np.ndarray | None = None


@dataclass(frozen=True)
class RunResult:
    """Every signal of a run with its prepared loop.

    ``signals`` holds the ``/signals`` datasets of :data:`ffopt.schema.SIGNALS` by name, the
    estimator traces only where the estimator records them; each is also an attribute
    (``result.y0``; a trace not recorded is None; ``task_index`` is ``task``).  ``failed_at`` is
    the sample index of the first non-finite value, or None; ``theta_noise_free``
    (n_tasks, n_a) the per-task estimates of the same experiment without noise, where no
    theta0 exists (the basis does not span the plant): the reference for the bias.
    """

    loop: PreparedLoop
    signals: dict[str, np.ndarray]
    tasks: TaskSummary
    failed_at: int | None
    theta_noise_free: np.ndarray | None = None

    def __getattr__(self, name: str):
        if name == "task_index":
            name = "task"
        if name in _SIGNAL_NAMES:
            return self.__dict__["signals"].get(name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
