"""The contract of a reference: a sampled signal split into tasks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class ReferenceSignal:
    """``r`` (N,) relative to ``start``, and ``task_starts`` (n_tasks + 1,).

    Task j is ``r[task_starts[j]:task_starts[j + 1]]``.  The loop is simulated in coordinates
    relative to ``start``, where it rests before the first task (zero initial conditions);
    results add ``start`` back (:attr:`absolute`).
    """

    r: np.ndarray
    task_starts: np.ndarray
    start: float = 0.0

    @property
    def absolute(self) -> np.ndarray:
        """The reference position, ``start + r``."""
        return self.r + self.start

    @property
    def n_tasks(self) -> int:
        return self.task_starts.size - 1

    def task_index(self) -> np.ndarray:
        """Task number of every sample, (N,) int."""
        return np.repeat(np.arange(self.n_tasks), np.diff(self.task_starts))


@runtime_checkable
class Reference(Protocol):
    """Anything that produces a :class:`ReferenceSignal` for a sample time."""

    #: The position where the loop rests before the first task [m].
    start: float
    #: The number of tasks.
    tasks: int

    def describe(self) -> str:
        """One line for the report's inputs (stored with every result)."""
        ...

    def n_samples(self, sample_time: float) -> float:
        """The length of :meth:`sample`, computed without sampling (may be huge)."""
        ...

    def task_starts(self, sample_time: float) -> np.ndarray:
        """(n_tasks + 1,) int64: the ``task_starts`` of :meth:`sample`, without sampling."""
        ...

    def sample(self, sample_time: float) -> ReferenceSignal: ...
