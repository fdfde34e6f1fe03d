"""Instruments for instrumental-variable estimation (docs/theory.md §4), one module each.

An instrument ``z(k)`` must be correlated with the regressor ``phi(k) = Psi(q) y_m(k)`` but not
with the equation error ``-(a(q) v)(k)``.  For the kernel every instrument is data, so that
any instrument works with every IV estimator's driver:

    z(k) = deterministic[k] + phi(k - delay)        (the second term only if delay >= 0)

(the kernel reads ``phi(k - delay)`` from the measured output's buffer, ``lookback`` samples
deeper than the basis needs).

A model-based ("refined") instrument, the noise-free regressor of a model simulated on the
reference, is a new module that fills ``deterministic``.
"""

from ffopt.instruments.base import Instrument, KernelInstrument
from ffopt.instruments.delayed import DelayedRegressor
from ffopt.instruments.reference import ReferenceRegressor

#: Every instrument kind, the default (the config's when ``method: iv`` names none) first.
#: The config's ``instrument`` models are generated from it (:mod:`ffopt.config.estimators`).
INSTRUMENTS: tuple[type, ...] = (ReferenceRegressor, DelayedRegressor)

__all__ = ["INSTRUMENTS", "DelayedRegressor", "Instrument", "KernelInstrument",
           "ReferenceRegressor"]  # fmt: skip
