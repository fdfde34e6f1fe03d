"""Rigid-body mass ``P(s) = 1 / (m s^2)``, the paper's case-study plant (Section IV.A)."""

from __future__ import annotations

from dataclasses import dataclass

from ffopt.feedforward.structure import DifferenceForm, difference_form
from ffopt.lti import DiscreteTF
from ffopt.statespace import DeltaStateSpace, rigid_body


@dataclass(frozen=True)
class RigidBodyMass:
    """A free mass ``m`` [kg]; force in, position out."""

    mass: float

    def describe(self) -> str:
        """One line for the report's inputs."""
        return f"mass {self.mass} kg"

    def discretize(self, sample_time: float) -> DiscreteTF:
        """ZOH-exact sampling, paper eq. (37): ``Ts^2/2 (q^-1 + q^-2) / (m (1 - 2q^-1 + q^-2))``."""
        gain = sample_time**2 / (2.0 * self.mass)
        return DiscreteTF([0.0, gain, gain], [1.0, -2.0, 1.0], sample_time)

    def state_space(self, sample_time: float) -> DeltaStateSpace:
        """Position and velocity, sampled in closed form."""
        return rigid_body(self.mass, sample_time)

    def difference_form(self, sample_time: float) -> DifferenceForm:
        """theta0 in the difference basis: the mass on acceleration, zero elsewhere."""
        return difference_form((), 2, self.mass, sample_time)
