"""A continuous transfer function ``num(s)/den(s)`` sampled by ZOH or Tustin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.feedforward.structure import DifferenceForm, difference_form, polished_roots
from ffopt.lti import DiscreteTF, continuous_to_discrete
from ffopt.statespace import DeltaStateSpace, companion, tustin, zoh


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

    def state_space(self, sample_time: float) -> DeltaStateSpace:
        """The balanced companion form of ``num/den``, sampled in delta form."""
        sample = zoh if self.discretization == "zoh" else tustin
        return sample(*companion(self.num, self.den), sample_time)

    def difference_form(self, sample_time: float) -> DifferenceForm | None:
        """theta0 in the difference basis (ZOH only; None for Tustin or a zero at s = 0)."""
        return (
            zoh_difference_form(self.num, self.den, sample_time)
            if (self.discretization == "zoh")
            else None
        )


def zoh_difference_form(num, den, sample_time: float, poles=None) -> DifferenceForm | None:
    """:func:`~ffopt.feedforward.structure.difference_form` of ``num(s)/den(s)``: the trailing
    zero coefficients of ``den`` are its integrators; ``poles`` (the others) default to the
    polished roots of the rest."""
    num = np.trim_zeros(np.asarray(num, float), "f")
    den = np.trim_zeros(np.asarray(den, float), "f")
    rest = np.trim_zeros(den, "b")
    integrators = den.size - rest.size
    if num.size == 0 or num[-1] == 0.0:
        return None  # B(1) = 0: no normalisation
    poles = polished_roots(rest) if poles is None else poles
    return difference_form(poles, integrators, float(rest[-1] / num[-1]), sample_time)
