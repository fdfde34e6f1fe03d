"""No estimation: the feedforward keeps ``theta_init`` for the whole run."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ffopt.estimators.base import EstimatorCode


@dataclass(frozen=True)
class NoEstimator:
    code: ClassVar[EstimatorCode] = EstimatorCode.NONE
    label: ClassVar[str] = "none (fixed feedforward)"

    def kernel_arguments(self, n_params: int) -> tuple[np.ndarray, float, float, int]:
        return np.zeros((n_params, n_params)), 1.0, np.inf, 0
