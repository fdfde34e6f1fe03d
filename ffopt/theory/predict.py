"""The theory of a loop's estimator: the function its estimator names (``Estimator.theory``,
``"module:function"``), where it applies."""

from __future__ import annotations

import importlib

import numpy as np

from ffopt.simulation.experiment import PreparedLoop
from ffopt.theory.responses import BiasPrediction


def applies(loop: PreparedLoop) -> bool:
    """Whether a first-order prediction exists for the loop: its estimator has a theory (batch
    LS and batch IV; not online estimation, where the controller changes every sample), the
    plant denominator is known (the shaper is a multiple of the plant numerator) and the plant
    does not change during the run (the theory is for a time-invariant loop)."""
    return (loop.experiment.estimator.theory is not None
            and loop.feedforward.denominator is not None and not loop.changes)  # fmt: skip


def predict(loop: PreparedLoop, variance: float, spread: bool = True) -> BiasPrediction:
    """The first-order prediction (mean and, with ``spread``, standard deviation after each
    task) for the loop's estimator; NaN where none :func:`applies`."""
    tt = loop.feedforward.theta_true
    theta_true = tt.theta if tt is not None else np.full(loop.n_params, np.nan)
    if not applies(loop):
        nan = np.full((loop.reference.n_tasks, loop.n_params), np.nan)
        return BiasPrediction(nan, nan, theta_true)
    module, name = loop.experiment.estimator.theory.split(":")
    return getattr(importlib.import_module(module), name)(loop, variance, spread=spread)
