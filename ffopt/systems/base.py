"""The contract every plant and feedback controller satisfies."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ffopt.lti import DiscreteTF
from ffopt.statespace import DeltaStateSpace


@runtime_checkable
class LinearSystem(Protocol):
    """An LTI SISO system that can be sampled at a given sample time."""

    def describe(self) -> str:
        """One line for the report's inputs (stored with every result)."""
        ...

    def discretize(self, sample_time: float) -> DiscreteTF:
        """The discrete transfer function at ``sample_time`` [s]: the description stored with
        the results, and the normalised plant of the shaper and theta0."""
        ...

    def state_space(self, sample_time: float) -> DeltaStateSpace:
        """The same system in the delta form the loop is simulated and analysed in
        (:mod:`ffopt.statespace`), never multiplied out."""
        ...
