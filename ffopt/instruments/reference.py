"""The reference instrument ``z(k) = Psi(q) r_s(k)`` (docs/theory.md §4).

The regressor the loop would see with perfect tracking (``y_m = r_s``): deterministic, hence
uncorrelated with the measurement noise in open and closed loop, and strongly correlated with
``phi`` once the feedback tracks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ffopt.instruments.base import KernelInstrument


@dataclass(frozen=True)
class ReferenceRegressor:
    kind: ClassVar[str] = "reference"
    lookback: ClassVar[int] = 0

    def describe(self) -> str:
        return "reference"

    def model_problems(self, spans_plant: bool) -> list[tuple[tuple, str]]:
        return []  # deterministic: uncorrelated with the noise whatever the basis

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return []

    def for_kernel(self, r_shaped: np.ndarray, basis: np.ndarray) -> KernelInstrument:
        n = r_shaped.size
        z = np.stack([np.convolve(r_shaped, row)[:n] for row in basis], axis=1)  # Psi(q) r_s
        return KernelInstrument(np.ascontiguousarray(z), -1)
