"""A continuous transfer function ``num(s)/den(s)`` sampled by ZOH or Tustin."""

from __future__ import annotations

from dataclasses import dataclass

from ffopt.lti import DiscreteTF, continuous_to_discrete


@dataclass(frozen=True)
class ContinuousTransferFunction:
    """Coefficients in descending powers of s; ``discretization`` is ``"zoh"`` or ``"tustin"``."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    discretization: str = "tustin"

    def describe(self) -> str:
        """One line for the report's inputs."""
        return f"continuous num {list(self.num)} den {list(self.den)} (s), {self.discretization}"

    def discretize(self, sample_time: float) -> DiscreteTF:
        return continuous_to_discrete(self.num, self.den, sample_time, self.discretization)
