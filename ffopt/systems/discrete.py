"""A transfer function given directly in powers of ``q^-1``."""

from __future__ import annotations

from dataclasses import dataclass

from ffopt.lti import DiscreteTF
from ffopt.statespace import DeltaStateSpace, from_polynomials


@dataclass(frozen=True)
class DiscreteTransferFunction:
    """``num[i]``, ``den[i]`` multiply ``q^-i``; used as given at any sample time."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    def describe(self) -> str:
        """One line for the report's inputs."""
        return f"discrete num {list(self.num)} den {list(self.den)} (q^-1)"

    def discretize(self, sample_time: float) -> DiscreteTF:
        return DiscreteTF(self.num, self.den, sample_time)

    def state_space(self, sample_time: float) -> DeltaStateSpace:
        """The difference equation itself (its coefficients are the definition)."""
        return from_polynomials(self.num, self.den, sample_time)
