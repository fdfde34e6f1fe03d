"""The contract every plant and feedback controller satisfies."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ffopt.lti import DiscreteTF


@runtime_checkable
class LinearSystem(Protocol):
    """An LTI SISO system that can be sampled at a given sample time."""

    def describe(self) -> str:
        """One line for the report's inputs (stored with every result)."""
        ...

    def discretize(self, sample_time: float) -> DiscreteTF:
        """The discrete transfer function simulated at ``sample_time`` [s]."""
        ...
