"""The contract of a reference: a sampled signal split into tasks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class ReferenceSignal:
    """``r`` (N,) and ``task_starts`` (n_tasks + 1,).

    Task j is ``r[task_starts[j]:task_starts[j + 1]]``.
    """

    r: np.ndarray
    task_starts: np.ndarray

    @property
    def n_tasks(self) -> int:
        return self.task_starts.size - 1

    def task_index(self) -> np.ndarray:
        """Task number of every sample, (N,) int."""
        return np.repeat(np.arange(self.n_tasks), np.diff(self.task_starts))


@runtime_checkable
class Reference(Protocol):
    """Anything that produces a :class:`ReferenceSignal` for a sample time."""

    def sample(self, sample_time: float) -> ReferenceSignal: ...
