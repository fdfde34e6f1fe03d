"""No feedback: ``C_fb = 0``, the feedforward alone drives the plant (open loop, Corollary 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.lti import DiscreteTF
from ffopt.statespace import DeltaStateSpace


@dataclass(frozen=True)
class NoFeedback:
    """The zero controller."""

    def describe(self) -> str:
        """One line for the report's inputs."""
        return "none (open loop)"

    def discretize(self, sample_time: float) -> DiscreteTF:
        return DiscreteTF([0.0], [1.0], sample_time)

    def state_space(self, sample_time: float) -> DeltaStateSpace:
        return DeltaStateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0, sample_time)
