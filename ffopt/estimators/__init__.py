"""Estimators of the feedforward parameter theta (paper Section II.B), one module each, known in
one registry.

Each module holds a frozen settings dataclass satisfying
:class:`~ffopt.estimators.base.Estimator`, its per-sample step compiled beside a plain numpy
twin, and its driver (the compiled loop of Fig. 1).  :data:`ESTIMATORS` lists them; the config
generates its ``estimator`` models from it (:mod:`ffopt.config.estimators`), and
:func:`register` adds one from outside the package (a test's, a user's).  Adding one is one new
module (``CONTRIBUTING.md`` walks through it).
"""

import contextlib

from ffopt.estimators.base import Estimator
from ffopt.estimators.batch_iv import (
    BatchInstrumentalVariables,
    accumulate_iv,
    instrumental_variables,
)
from ffopt.estimators.batch_ls import BatchLeastSquares, accumulate, least_squares
from ffopt.estimators.batch_oe import BatchOutputError, output_error_fit
from ffopt.estimators.none import NoEstimator
from ffopt.estimators.recursive_iv import RecursiveInstrumentalVariables, recursive_iv_update
from ffopt.estimators.recursive_oe import RecursiveOutputError, recursive_oe_update
from ffopt.estimators.rls import RecursiveLeastSquares, RLSFilter, RLSSettings, rls_update

#: Every estimator kind, by (mode, method); within a mode the first is the default method.
ESTIMATORS: list[type] = [
    NoEstimator,
    BatchLeastSquares,
    BatchInstrumentalVariables,
    BatchOutputError,
    RecursiveLeastSquares,
    RecursiveInstrumentalVariables,
    RecursiveOutputError,
]


def register(cls: type) -> type:
    """Add an estimator class to :data:`ESTIMATORS` (usable as a decorator); its ``(mode,
    method)`` must be new.  The config's models follow at the next validation."""
    key = (cls.mode, cls.method)
    if any((c.mode, c.method) == key for c in ESTIMATORS if c is not cls):
        raise ValueError(f"an estimator with mode {cls.mode!r} and method {cls.method!r} exists")
    if cls not in ESTIMATORS:
        ESTIMATORS.append(cls)
    return cls


@contextlib.contextmanager
def registered(cls: type):
    """:func:`register` for the duration of a block (a test's estimator), then removed."""
    added = cls not in ESTIMATORS
    register(cls)
    try:
        yield cls
    finally:
        if added:
            ESTIMATORS.remove(cls)


def registry_version() -> tuple:
    """What the generated config models depend on (changes when :func:`register` adds one)."""
    return tuple(ESTIMATORS)


__all__ = [
    "ESTIMATORS",
    "BatchInstrumentalVariables",
    "BatchLeastSquares",
    "BatchOutputError",
    "Estimator",
    "NoEstimator",
    "RLSFilter",
    "RLSSettings",
    "RecursiveInstrumentalVariables",
    "RecursiveLeastSquares",
    "RecursiveOutputError",
    "accumulate",
    "accumulate_iv",
    "instrumental_variables",
    "least_squares",
    "output_error_fit",
    "recursive_iv_update",
    "recursive_oe_update",
    "register",
    "registered",
    "registry_version",
    "rls_update",
]
