"""The estimator contract and the codes the compiled kernel dispatches on."""

from __future__ import annotations

from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np


class EstimatorCode(IntEnum):
    """Dispatch codes of :func:`ffopt.simulation.kernel.simulate_kernel`."""

    NONE = 0
    BATCH_LS = 1
    ONLINE_RLS = 2


@runtime_checkable
class Estimator(Protocol):
    """Settings of one estimator, turned into the kernel's numeric arguments."""

    code: EstimatorCode
    label: str

    def kernel_arguments(self, n_params: int) -> tuple[np.ndarray, float, float, int]:
        """``(P0, forgetting, covariance_limit, initial_window)`` for the kernel."""
        ...
