"""Estimators of the feedforward parameter theta (paper Section II.B).

One module per estimator, each with a plain numpy reference function (state in, state out), an
in-place compiled update used by the simulation kernel, and a frozen settings dataclass that
satisfies :class:`~ffopt.estimators.base.Estimator`.  Adding one (e.g. instrumental variables)
is one new module plus one dispatch branch in :mod:`ffopt.simulation.kernel`.
"""

from ffopt.estimators.base import Estimator, EstimatorCode
from ffopt.estimators.batch_ls import BatchLeastSquares, least_squares
from ffopt.estimators.none import NoEstimator
from ffopt.estimators.rls import RecursiveLeastSquares, RLSFilter, rls_update

__all__ = [
    "BatchLeastSquares",
    "Estimator",
    "EstimatorCode",
    "NoEstimator",
    "RLSFilter",
    "RecursiveLeastSquares",
    "least_squares",
    "rls_update",
]
