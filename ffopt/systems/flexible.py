"""A rigid body with flexible modes, paper eq. (36), sampled exactly behind a zero-order hold.

    P(s) = 1 / (m s^2) + sum_i (k_i + c_i s) / (s^2 + 2 zeta_i omega_i s + omega_i^2)

with ``omega_i = 2 pi f_i``: ``k_i`` the mode's gain (``gain``) and ``c_i`` its velocity gain
(``velocity_gain``, e.g. from a non-collocated sensor).  ZOH sampling is linear in the transfer
function, so the rigid body (exact closed form, eq. 37) and each mode (second order) are
sampled on their own and summed as discrete transfer functions: no high-order companion
matrix whose exponential would lose digits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ffopt.feedforward.structure import polished_roots
from ffopt.lti import DiscreteTF, continuous_to_discrete, poly_add, poly_mul
from ffopt.statespace import DeltaStateSpace, companion, parallel, zoh
from ffopt.systems.continuous import zoh_difference_form
from ffopt.systems.mass import RigidBodyMass


@dataclass(frozen=True)
class FlexibleMode:
    """One mode: ``frequency`` [Hz], ``damping`` (zeta), ``gain`` [m/N s^-2], ``velocity_gain``."""

    frequency: float
    damping: float
    gain: float
    velocity_gain: float = 0.0

    def describe(self) -> str:
        """One line for the report's inputs."""
        return f"{self.frequency} Hz, damping {self.damping}, gain {self.gain}" + (
            f", velocity gain {self.velocity_gain}" if self.velocity_gain else ""
        )

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` in descending powers of s."""
        omega = 2 * math.pi * self.frequency
        num = np.array([self.velocity_gain, self.gain])
        den = np.array([1.0, 2 * self.damping * omega, omega**2])
        return num, den


@dataclass(frozen=True)
class FlexiblePlant:
    """Eq. (36): a rigid body of ``mass`` [kg] plus ``modes``."""

    mass: float
    modes: tuple[FlexibleMode, ...]

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole plant as one ``num(s)/den(s)`` (descending powers of s)."""
        num, den = np.array([1.0]), np.array([self.mass, 0.0, 0.0])
        for mode in self.modes:
            n, d = mode.continuous()
            num = np.polyadd(np.polymul(num, d), np.polymul(n, den))
            den = np.polymul(den, d)
        return num, den

    def describe(self) -> str:
        """One line for the report's inputs."""
        modes = "; ".join(m.describe() for m in self.modes)
        return f"flexible: mass {self.mass} kg, {len(self.modes)} mode(s): {modes}"

    def discretize(self, sample_time: float) -> DiscreteTF:
        total = RigidBodyMass(self.mass).discretize(sample_time)
        num, den = total.num, total.den
        for mode in self.modes:
            n, d = mode.continuous()
            part = continuous_to_discrete(n, d, sample_time, "zoh")
            num = poly_add(poly_mul(num, part.den), poly_mul(part.num, den))
            den = poly_mul(den, part.den)
        return DiscreteTF(num, den, sample_time)

    def state_space(self, sample_time: float) -> DeltaStateSpace:
        """Eq. (36)'s structure kept: the rigid body (closed form) and each mode (two states,
        ZOH) side by side; the expanded polynomials of :meth:`discretize` are only stored."""
        parts = [RigidBodyMass(self.mass).state_space(sample_time)]
        parts += [zoh(*companion(*mode.continuous()), sample_time) for mode in self.modes]
        return parallel(*parts)

    def difference_form(self, sample_time: float):
        """theta0 in the difference basis, from each mode's own poles (never the roots of the
        expanded denominator)."""
        num, den = self.continuous()
        poles = [p for m in self.modes for p in polished_roots(m.continuous()[1])]
        return zoh_difference_form(num, den, sample_time, poles=np.array(poles))
