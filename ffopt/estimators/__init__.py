"""Estimators of the feedforward parameter theta (paper Section II.B), one module each.

Each module holds a frozen settings dataclass satisfying
:class:`~ffopt.estimators.base.Estimator`, its per-sample step compiled beside a plain numpy
twin, and its driver (the compiled loop of Fig. 1).  Adding one is one new module plus its
config model (``CONTRIBUTING.md`` walks through it).
"""

from ffopt.estimators.base import Estimator
from ffopt.estimators.batch_iv import (
    BatchInstrumentalVariables,
    accumulate_iv,
    instrumental_variables,
)
from ffopt.estimators.batch_ls import BatchLeastSquares, accumulate, least_squares
from ffopt.estimators.none import NoEstimator
from ffopt.estimators.riv import RecursiveInstrumentalVariables, riv_update
from ffopt.estimators.rls import RecursiveLeastSquares, RLSFilter, RLSSettings, rls_update

__all__ = [
    "BatchInstrumentalVariables",
    "BatchLeastSquares",
    "Estimator",
    "NoEstimator",
    "RLSFilter",
    "RLSSettings",
    "RecursiveInstrumentalVariables",
    "RecursiveLeastSquares",
    "accumulate",
    "accumulate_iv",
    "instrumental_variables",
    "least_squares",
    "riv_update",
    "rls_update",
]
