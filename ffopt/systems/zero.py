"""No feedback: ``C_fb = 0``, the feedforward alone drives the plant (open loop, Corollary 2)."""

from __future__ import annotations

from dataclasses import dataclass

from ffopt.lti import DiscreteTF


@dataclass(frozen=True)
class NoFeedback:
    """The zero controller."""

    def describe(self) -> str:
        """One line for the report's inputs."""
        return "none (open loop)"

    def discretize(self, sample_time: float) -> DiscreteTF:
        return DiscreteTF([0.0], [1.0], sample_time)
